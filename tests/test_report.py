"""The calibration report: one self-contained page, its contents checked in chromium, offline."""

from __future__ import annotations

import base64
import json
import math
import re
import statistics
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from conftest import CHROMIUM_FLAGS, chromium_executable, require
from identification.cli import main
from identification.report.report_page import (
    Z_95,
    MisfitTest,
    NoiseRow,
    ParameterRow,
    ReportData,
    project_report_data,
    render_report,
)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(folder / "campaign"), "--report", str(folder / "report.html"), "--quiet"]) == 0
    result = json.loads((folder / "campaign" / "result.json").read_text())
    return folder / "report.html", result


class _Node:
    """An element of the page: its tag, attributes, children and text, as the parser read them."""

    def __init__(self, tag: str, attrs: dict[str, str], parent: _Node | None) -> None:
        self.tag, self.attrs, self.parent, self.children = tag, attrs, parent, []

    def text(self) -> str:
        return "".join(c if isinstance(c, str) else c.text() for c in self.children)

    def iter(self, tag: str | None = None):
        for child in self.children:
            if isinstance(child, _Node):
                if tag is None or child.tag == tag:
                    yield child
                yield from child.iter(tag)

    def by_id(self, element_id: str) -> _Node:
        found = [n for n in self.iter() if n.attrs.get("id") == element_id]
        assert len(found) == 1, f"{len(found)} elements with id {element_id!r}"
        return found[0]


class _Page(HTMLParser):
    """The page as a tree (html.parser: the standard library's own reading of HTML)."""

    VOID = {"meta", "img", "br", "hr", "input", "link"}

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.root = self._at = _Node("#document", {}, None)
        self.feed(text)
        self.close()

    def handle_starttag(self, tag, attrs):
        node = _Node(tag, {k: v or "" for k, v in attrs}, self._at)
        self._at.children.append(node)
        if tag not in self.VOID:
            self._at = node

    def handle_startendtag(self, tag, attrs):
        self._at.children.append(_Node(tag, {k: v or "" for k, v in attrs}, self._at))

    def handle_endtag(self, tag):
        node = self._at
        while node is not None and node.tag != tag:
            node = node.parent
        assert node is not None, f"</{tag}> closes nothing"
        self._at = node.parent

    def handle_data(self, data):
        self._at.children.append(data)


def _page(text: str) -> _Node:
    return _Page(text).root


def _table(page: _Node, table_id: str) -> list[dict[str, str]]:
    """A table's rows as ``{header: cell text}``."""
    rows = list(page.by_id(table_id).iter("tr"))
    header = [c.text() for c in rows[0].iter("th")]
    out = []
    for row in rows[1:]:
        cells = [c.text() for c in row.iter() if c.tag in ("td", "th")]
        assert len(cells) == len(header), (header, cells)
        out.append(dict(zip(header, cells)))
    return out


def _interval(text: str) -> tuple[float, float]:
    low, high = text.strip("[]").split(",")
    return float(low), float(high)


def test_report_holds_the_results_numbers_and_nothing_external(demo):
    path, result = demo
    text = path.read_text()
    page = _page(text)
    rows = {r["parameter"]: r for r in _table(page, "parameter-table")}
    truth = json.loads((path.parent / "campaign" / "truth.json").read_text())
    z = statistics.NormalDist().inv_cdf(0.975)
    for key, value in result["parameters"].items():
        std = result["std"][key]
        assert float(rows[key]["value"]) == pytest.approx(value, abs=5e-5), key
        assert float(rows[key]["std"]) == pytest.approx(std, rel=5e-3), key
        low, high = _interval(rows[key]["95 % interval"])
        assert low == pytest.approx(value - z * std, abs=5e-5) and high == pytest.approx(value + z * std, abs=5e-5)
        assert float(rows[key]["true"]) == pytest.approx(truth.get(key, 0.0), abs=5e-4), key
        # the Cramer-Rao bound, simulated from the demo's stated noise: close to the std, not it
        assert 0.0 < float(rows[key]["Cramer-Rao bound"]) < 1.5 * std, key
    assert any(float(r["Cramer-Rao bound"]) != pytest.approx(float(r["std"]), rel=1e-3) for r in rows.values())
    # the heat map is the fit's correlation matrix, stage by stage
    heat = _table(page, "correlation-heatmap")
    plane = result["stages"]["plane"]["correlation"]
    for i in range(len(plane["keys"])):
        for j in range(len(plane["keys"])):
            assert float(heat[i][str(j + 1)]) == pytest.approx(plane["matrix"][i][j], abs=0.006)
    # residuals: the plane file's readings, its visits and one residual per knot
    residual = {r["file"]: r for r in _table(page, "residual-table")}
    plane_csv = (path.parent / "campaign" / "plane.csv").read_text().splitlines()[1:]
    knots = {line.split(",")[0] for line in plane_csv}
    row = residual["plane (stage 1), per knot"]
    assert int(row["rows"]) == len(plane_csv) and int(row["residuals"]) == len(knots)
    assert int(row["residuals"]) == result["stages"]["plane"]["n_observations"]
    assert float(row["rms after"]) == pytest.approx(result["stages"]["plane"]["residual_rms"] * 1e3, rel=1e-3)
    edges_csv = (path.parent / "campaign" / "edges.csv").read_text().splitlines()[1:]
    row = residual["edges (stage 2), per crossing"]
    assert int(row["rows"]) == int(row["residuals"]) == len(edges_csv)
    # the misfit tests are result.json's: the same statistics, and the verdict its checks give
    misfit = _table(page, "misfit-table")
    assert [m["residuals"] for m in misfit] == ["stage 1 (plane)", "stage 1 (plane), visit spreads",
                                                "stage 2 (edges)"]
    recorded = [result["misfit"]["plane"]["residuals"], result["misfit"]["plane"]["spreads"],
                result["misfit"]["edges"]["residuals"]]
    for row, test in zip(misfit, recorded):
        assert float(row["chi-square"]) == pytest.approx(test["chi_square"], rel=1e-3)
        assert int(row["dof"]) == test["dof"] and row["verdict"] == "passes"
    assert not result["checks"]
    _check_sections_and_histograms(page)
    # nothing loaded from elsewhere: no src or href to a server (the embedded scene is escaped
    # inside srcdoc; chromium checks it offline below)
    assert not re.search(r"(?:src|href)\s*=\s*['\"](?:https?:)?//", text)
    images = re.findall(r"src='data:image/png;base64,([^']+)'", text)
    assert len(images) == 2  # the singular values and the positioning map; the histograms are SVG
    assert all(base64.b64decode(i)[:8] == b"\x89PNG\r\n\x1a\n" for i in images)


def _check_sections_and_histograms(page: _Node) -> None:
    """One title per section and per figure; every histogram counts its residuals in 10 bins or more."""
    titles = [h.text() for h in page.iter("h2")]
    assert len(titles) == len(set(titles)), titles
    ids = [n.attrs["id"] for n in page.iter() if "id" in n.attrs]
    assert len(ids) == len(set(ids)), ids
    figures = [s.attrs["aria-label"] for s in page.iter("svg")]
    assert len(figures) == len(set(figures)), figures
    residual = _table(page, "residual-table")
    histograms = {s.attrs["aria-label"]: s for s in page.iter("svg") if "histogram" in s.attrs.get("class", "")}
    assert len(histograms) == 2 * len(residual)
    for row in residual:
        for stage in ("before", "after"):
            svg = histograms[f"{row['file']}, {row['unit']}: {stage}"]
            counts = [int(r.attrs["data-count"]) for r in svg.iter("rect")]
            assert sum(counts) == int(row["residuals"]) == int(svg.attrs["data-residuals"])
            assert len(counts) >= 10
            # the after-histogram is drawn on its own scale: its residuals spread over several bars
            assert sum(c > 0 for c in counts) >= 3, (row["file"], stage, counts)


def test_misfit_statistics_are_the_sums_written_out():
    from identification.delta4.commands import _simulate
    from identification.delta4.cramer_rao import with_grid
    from identification.delta4.procedure import calibrate, calibration_kinematics
    from identification.delta4.report import delta_report_data
    from identification.delta4.setup import paper_setup

    setup = with_grid(paper_setup(), knots=(4, 4))
    truth = {"delta_x_deg": 0.4, "theta1_off_deg": -0.3, "d_x_mm": 1.0}
    robot, _, plane, edges = _simulate(setup, truth, None, 3, 0.1, 0.05)
    result = calibrate(calibration_kinematics(robot, setup), setup, plane, edges)
    data = delta_report_data(result, setup, plane, edges, noise_mm=0.1, edge_noise_deg=0.05, scene=False)
    misfit = {m.name: m for m in data.misfit}
    sigma_joint = math.radians(0.05) / math.sqrt(3.0)
    edges_chi2 = float(np.sum((result.edges.residuals / sigma_joint) ** 2))
    assert misfit["stage 2 (edges)"].statistic == pytest.approx(edges_chi2, rel=1e-9)
    assert misfit["stage 2 (edges)"].dof == len(edges) - len(result.edges.keys)
    # stage 1: 16 knots, each the weighted mean of 2 visits of 30 readings: with the paper's
    # weights near 1/2, a row's std is close to sigma / sqrt(60), so chi2 / dof is near 1
    plane_stat = misfit["stage 1 (plane)"]
    assert plane_stat.dof == 16 - 6
    sigma_row = 1e-4 / math.sqrt(3.0) / math.sqrt(60)
    approx = float(np.sum((result.plane.residuals / sigma_row) ** 2))
    assert plane_stat.statistic == pytest.approx(approx, rel=0.05)
    assert plane_stat.passed
    # the test fails when the stated noise is ten times too small
    tight = delta_report_data(result, setup, plane, edges, noise_mm=0.01, edge_noise_deg=0.005, scene=False)
    assert not any(m.passed for m in tight.misfit)
    # positioning error before and after: the true robot's, the nominal error is millimetres
    assert max(data.positioning.before_mm) > 1.0 > max(data.positioning.after_mm)


def test_report_from_a_plain_dict_any_robot():
    page = render_report({
        "title": "UR5 tracker calibration",
        "parameters": [{"key": "shoulder_pan_joint_off_deg", "value": 0.12, "std": 0.01, "bound": 0.009}],
        "correlation_keys": ["shoulder_pan_joint_off_deg"], "correlation": [[1.0]],
        "residuals": [{"name": "tracker", "unit": "mm", "before": [1.0, -2.0], "after": [0.01, -0.02]}],
        "misfit": [{"name": "tracker", "statistic": 3.0, "dof": 1, "p_value": 0.08, "passed": True}],
    })
    assert "shoulder_pan_joint_off_deg" in page and "UR5 tracker calibration" in page
    with pytest.raises(ValueError, match="unknown report fields"):
        ReportData.from_dict({"title": "x", "parameters": [], "colour": 1})


def test_report_renders_in_chromium_offline_without_console_errors(demo):
    path, _ = demo
    sync_api = require("playwright.sync_api")
    errors, requests = [], []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium_executable(), args=list(CHROMIUM_FLAGS))
        try:
            context = browser.new_context(offline=True, viewport={"width": 1200, "height": 900})
            context.route("**/*", lambda route: (requests.append(route.request.url), route.continue_()))
            page = context.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(Path(path).resolve().as_uri())
            assert page.locator("#parameter-table tr").count() == 10
            assert page.locator("#correlation-heatmap td").count() > 81
            for image in page.locator("img").all():
                assert image.evaluate("i => i.complete && i.naturalWidth > 0")
            frame = page.frame_locator("#scene-frame")
            frame.locator("canvas").first.wait_for(timeout=30_000)
            scene = page.frames[1]
            lines = ("() => { let n = 0; window.viewer.scene.traverse(o => { if (o.isLineSegments) n++; }); "
                     "return n >= 3; }")
            scene.wait_for_function(lines, timeout=30_000)
            page.wait_for_timeout(500)
        finally:
            browser.close()
    assert errors == []
    assert all(url.startswith(("file://", "about:", "data:")) for url in requests), requests


@pytest.fixture(scope="module")
def ur5_project(tmp_path_factory, ur5_urdf):
    """The UR5 example with a project of two files: the tracker's rows read twice at every pose (so
    rows are not poses) and the camera's poses (3 mm and 3 deg components a row), one candidate."""
    import shutil
    import subprocess
    import sys

    folder = tmp_path_factory.mktemp("ur5") / "ur5"
    shutil.copytree(Path(__file__).parents[1] / "examples" / "ur5", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py")], check=True, capture_output=True)
    header, *lines = (folder / "tracker.csv").read_text().splitlines()
    (folder / "twice.csv").write_text("\n".join([header, *(line for line in lines for _ in range(2))]) + "\n")
    (folder / "both.toml").write_text("""
[robot]
model = "ur5_robot.urdf"

[parameters]
identify = ["base", "offsets", "elbow_joint_pz_mm", "wrist_1_joint_py_mm"]
candidates = { offsets = ["base", "offsets"] }

[[measurements]]
name = "tracker"
type = "point"
frame = "tool0"
point_mm = [50.0, 0.0, 100.0]
data = "twice.csv"
noise_mm = 0.01

[[measurements]]
name = "camera"
type = "pose"
frame = "tool0"
data = "camera.csv"
noise_mm = 0.05
noise_deg = 0.02
""")
    return folder


def _csv_rows(path: Path) -> list[tuple[str, ...]]:
    return [tuple(line.split(",")) for line in path.read_text().splitlines()[1:]]


def test_calibrate_report_of_any_robot_holds_the_results_numbers_and_honest_counts(ur5_project):
    folder = ur5_project
    report, out = folder / "report.html", folder / "result.json"
    assert main(["calibrate", str(folder / "both.toml"), "--select", "--folds", "3", "--validate", "0.2",
                 "--bootstrap", "4", "--json", str(out), "--report", str(report), "--quiet"]) == 0
    result = json.loads(out.read_text())
    page = _page(report.read_text())
    # the fit table: every identified key's value, std, interval and bootstrap interval, and no
    # column whose title it does not fill (the std is the fit's, so no bound column repeats it)
    table = _table(page, "parameter-table")
    assert list(table[0]) == ["parameter", "value", "std", "95 % interval", "bootstrap 95 % interval",
                              "bootstrap std", "note"]
    rows = {r["parameter"]: r for r in table}
    assert set(rows) == set(result["parameters"])
    z = statistics.NormalDist().inv_cdf(0.975)
    for key in result["identified"]:
        value, std = result["parameters"][key], result["std"][key]
        assert float(rows[key]["value"]) == pytest.approx(value, abs=std / 20), key
        assert float(rows[key]["std"]) == pytest.approx(std, rel=5e-3), key
        low, high = _interval(rows[key]["95 % interval"])
        assert low == pytest.approx(value - z * std, abs=std / 20) and high == pytest.approx(value + z * std, abs=std / 20)
        boot_low, boot_high = _interval(rows[key]["bootstrap 95 % interval"])
        recorded = result["bootstrap"]["interval_95"][key]
        assert (boot_low, boot_high) == pytest.approx(recorded, abs=std / 20), key
        assert float(rows[key]["bootstrap std"]) == pytest.approx(result["bootstrap"]["std"][key], rel=5e-3)
    # a dropped key says so, with what absorbed it, and no value of 0
    assert result["dropped"]
    for dropped in result["dropped"]:
        row = rows[dropped["key"]]
        assert row["value"] == "dropped" and row["std"] == "-" and row["95 % interval"] == "-"
        for key, units in dropped["absorbed_by"].items():
            assert f"{units:+.4g} {key}" in row["note"], row["note"]
    # per file and unit: poses, rows and residuals counted apart from the fit (the CSVs, the kinds)
    residual = {(r["file"], r["unit"]): r for r in _table(page, "residual-table")}
    assert set(residual) == {("tracker (point)", "mm"), ("camera (pose)", "mm"), ("camera (pose)", "deg")}
    held_out = {(r["file"], r["unit"]): r for r in _table(page, "held-out-table")}
    # the generator reads both instruments at the same configurations: one pose, three rows
    joints = {tuple(round(float(v), 6) for v in row[:6])
              for source in ("twice.csv", "camera.csv") for row in _csv_rows(folder / source)}
    held_poses = round(0.2 * len(joints))
    assert result["validation"]["poses"] == held_poses
    for (name, unit), row in residual.items():
        fitted, held = int(row["rows"]), int(held_out[(name.split(" ")[0], unit)]["held-out rows"])
        source, reads = ("twice.csv", 2) if name.startswith("tracker") else ("camera.csv", 1)
        assert fitted + held == len(_csv_rows(folder / source))
        assert int(row["residuals"]) == 3 * fitted  # x, y, z; or a rotation's three log3 components
        assert int(row["poses"]) == fitted // reads == len(joints) - held_poses
    said = next(p.text() for p in page.iter("p") if "held out of the fit" in p.text())
    assert said.startswith(f"{held_poses} poses held out"), said
    for (name, unit), row in held_out.items():
        assert float(row["rms calibrated"]) == pytest.approx(result["validation"]["calibrated"][name][f"rms_{unit}"],
                                                             rel=1e-3)
    cv = {(r["file"], r["unit"]): r for r in _table(page, "cross-validation-table")}
    for (name, unit), row in cv.items():
        assert float(row["held-out rms"]) == pytest.approx(result["cross_validation"]["rms"][name][f"rms_{unit}"],
                                                           rel=1e-3)
    assert len(cv) == 3
    # the noise and the selection, as result.json has them
    noise = {r["noise"]: r for r in _table(page, "noise-table")}
    assert set(noise) == {"tracker (mm per coordinate)", "camera (mm per coordinate)", "camera (deg per angle)"}
    assert float(noise["camera (deg per angle)"]["used"]) == pytest.approx(result["noise"]["camera"]["used_deg"],
                                                                         rel=1e-3)
    selection = _table(page, "selection-table")
    assert [r["candidate"].replace(" (recommended)", "") for r in selection] == [
        c["name"] for c in result["selection"]["candidates"]]
    # the misfit row names the noise it assumed, each file's, in its own words
    (misfit,) = _table(page, "misfit-table")
    assert float(misfit["chi-square"]) == pytest.approx(result["chi_square"], rel=1e-3)
    for words in ("tracker 0.01 mm per coordinate", "camera 0.05 mm per coordinate", "camera 0.02 deg per angle"):
        assert words in misfit["noise assumed"], misfit["noise assumed"]
    assert "[[measurements]]" not in misfit["noise assumed"]
    _check_sections_and_histograms(page)
    # the histograms count the residuals they say: the fit's after-residuals, bar by bar
    svg = next(s for s in page.iter("svg") if s.attrs["aria-label"] == "tracker (point), mm: after")
    bars = [(float(r.attrs["data-low"]), float(r.attrs["data-high"]), int(r.attrs["data-count"]))
            for r in svg.iter("rect")]
    assert bars[0][0] == pytest.approx(-bars[-1][1], rel=1e-5)
    assert bars[-1][1] == pytest.approx(float(residual[("tracker (point)", "mm")]["max |after|"]), rel=1e-3)


def test_the_histogram_bins_follow_the_rice_rule_between_10_and_50():
    from identification.report.report_page import histogram_bins

    assert [histogram_bins(n) for n in (0, 5, 125, 1000, 15625, 10**6)] == [0, 10, 10, 20, 50, 50]
    values = np.linspace(-1.0, 1.0, 1000) ** 3
    page = _page(render_report({"title": "t", "parameters": [], "residuals": [
        {"name": "f", "unit": "mm", "before": (100 * values).tolist(), "after": values.tolist()}]}))
    after = next(s for s in page.iter("svg") if s.attrs["aria-label"] == "f, mm: after")
    counts = [int(r.attrs["data-count"]) for r in after.iter("rect")]
    edges = np.linspace(-1.0, 1.0, 21)
    assert counts == np.histogram(values, bins=edges)[0].tolist()


def test_a_bound_column_shows_only_a_bound_and_a_dropped_key_no_value():
    page = _page(render_report({"title": "t", "parameters": [
        {"key": "a_mm", "value": 1.0, "std": 0.1},
        {"key": "b_deg", "value": 0.0, "dropped": "+1 a_mm"},
    ]}))
    rows = _table(page, "parameter-table")
    assert "Cramer-Rao bound" not in rows[0]
    assert rows[1]["value"] == "dropped" and "absorbed by +1 a_mm" in rows[1]["note"]
    with_bound = _table(_page(render_report({"title": "t", "parameters": [
        {"key": "a_mm", "value": 1.0, "std": 0.1, "bound": 0.08}]})), "parameter-table")
    assert with_bound[0]["Cramer-Rao bound"] == "0.08"


def test_identify_report_tests_the_residuals_against_the_setups_stated_noise(tmp_path):
    from identification.delta4.cramer_rao import with_grid
    from identification.delta4.setup import load_setup, paper_setup, write_setup

    setup = with_grid(paper_setup(), knots=(4, 4))
    write_setup(setup, tmp_path / "input.toml")
    (tmp_path / "truth.json").write_text('{"delta_x_deg": 0.3, "theta2_off_deg": -0.4, "d_y_mm": 1.5}')
    campaign = tmp_path / "campaign"
    assert main(["simulate", "--setup", str(tmp_path / "input.toml"), "--truth", str(tmp_path / "truth.json"),
                 "--out", str(campaign)]) == 0
    stated = load_setup(campaign / "setup.toml")
    report = tmp_path / "report.html"
    assert main(["identify", "--setup", str(campaign / "setup.toml"), "--plane", str(campaign / "plane.csv"),
                 "--edges", str(campaign / "edges.csv"), "--report", str(report), "--quiet"]) == 0
    text = report.read_text()
    assert stated.sensor_noise is not None  # simulate writes the noise it added as the stated noise
    misfit = {m["residuals"]: m for m in _table(_page(text), "misfit-table")}
    assert f"std {stated.sensor_noise * 1e3:.3g} mm" in misfit["stage 1 (plane)"]["noise assumed"]
    assert misfit["stage 1 (plane)"]["verdict"] == "passes"
    assert "id='scene-frame'" in text


# ---- the figures of the page, one function at a time ---------------------------------------------------


def _cells(text: str, table_id: str) -> list[dict[str, str]]:
    return _table(_page(text), table_id)


@pytest.mark.parametrize("std, digits", [(None, 4), (math.inf, 4), (0.0, 4), (-1.0, 4), (0.5, 4), (1e-3, 4),
                                         (0.99e-3, 5), (1e-4, 5), (5e-6, 7), (1e-9, 10), (1e-12, 10), (20.0, 4)])
def test_a_value_shows_a_tenth_of_its_stds_first_digit(std, digits):
    row = {"key": "a_mm", "value": 1.0, "std": std}
    (cells,) = _cells(render_report({"title": "t", "parameters": [row]}), "parameter-table")
    assert cells["value"] == f"{1.0:.{digits}f}"


def test_the_parameter_table_shows_each_figure_of_a_row():
    rows = [
        {"key": "a_mm", "value": 1.23456789, "std": 0.0123, "bound": 0.0111, "truth": 1.2,
         "bootstrap": [1.2, 1.27], "bootstrap_std": 0.0222, "note": "prior 1.2 +- 0.05"},
        {"key": "b_deg", "value": -0.5, "std": None, "truth": -0.4},
        {"key": "c_mm", "value": 0.0, "dropped": "+1 a_mm", "truth": 0.3},
    ]
    cells = _cells(render_report({"title": "t", "parameters": rows, "bootstrap": {"resamples": 40, "poses": 12,
                                                                                "failed": 2}}), "parameter-table")
    a, b, c = cells
    low, high = 1.23456789 - Z_95 * 0.0123, 1.23456789 + Z_95 * 0.0123
    assert a == {"parameter": "a_mm", "true": "1.200", "value": "1.2346", "std": "0.0123",
                 "95 % interval": f"[{low:.4f}, {high:.4f}]", "bootstrap 95 % interval": "[1.2000, 1.2700]",
                 "bootstrap std": "0.0222", "Cramer-Rao bound": "0.0111", "error": "+0.0346",
                 "note": "prior 1.2 +- 0.05"}
    assert b["std"] == "-" and b["95 % interval"] == "-" and b["bootstrap 95 % interval"] == "-"
    assert b["bootstrap std"] == "-" and b["Cramer-Rao bound"] == "-" and b["error"] == "-0.1000"
    assert (c["value"], c["std"], c["95 % interval"], c["error"]) == ("dropped", "-", "-", "-")
    assert c["note"] == "absorbed by +1 a_mm" and c["true"] == "0.300"
    page = render_report({"title": "t", "parameters": rows, "bootstrap": {"resamples": 40, "poses": 12, "failed": 2}})
    assert "40 refits on 12 poses drawn with replacement (2 failed)" in page
    assert ParameterRow("a", 2.0, 0.5).interval_95 == (2.0 - Z_95 * 0.5, 2.0 + Z_95 * 0.5)
    assert ParameterRow("a", 2.0, math.nan).interval_95 is None and ParameterRow("a", 2.0).interval_95 is None
    assert ParameterRow("a", 2.0, 0.5, dropped="x").interval_95 is None


def test_a_histogram_scales_to_its_tallest_bar_and_an_empty_one_draws_no_bar():
    """Counts up to 3: the tallest bar reaches the top of the plot, inside the picture, and the axis
    says 3; a set without a finite residual draws bars of no height on +-1, and no table figure."""
    text = render_report({"title": "t", "parameters": [], "residuals": [
        {"name": "a", "unit": "mm", "before": [0.1, 0.11, 0.12, -0.4, 0.4], "after": [math.nan]},
        {"name": "b", "unit": "mm", "before": [], "after": []}]})
    svgs = list(_page(text).iter("svg"))
    drawn, empty = svgs[0], svgs[1]
    bars = list(drawn.iter("rect"))
    counts = [int(r.attrs["data-count"]) for r in bars]
    assert max(counts) == 3
    (axis,) = list(drawn.iter("line"))
    y_axis = float(axis.attrs["y1"])
    heights = [float(r.attrs["height"]) for r in bars]
    top = y_axis - max(heights)
    assert 0.0 < top < y_axis / 2  # the tallest bar fills most of the plot, inside the picture
    assert heights == pytest.approx([max(heights) * c / 3 for c in counts], abs=0.01)
    labels = [t.text() for t in drawn.iter("text")]
    assert "3" in labels and "1" not in labels
    assert empty.attrs["data-residuals"] == "0"
    assert {float(r.attrs["height"]) for r in empty.iter("rect")} == {0.0}
    labels = [t.text() for t in empty.iter("text")]
    assert "-1" in labels and "1" in labels and "0" in labels
    # before and after in colours of their own
    fills = [{r.attrs["fill"] for r in svg.iter("rect")} for svg in svgs[:2]]
    assert len(fills[0]) == len(fills[1]) == 1 and fills[0] != fills[1] and "None" not in fills[0] | fills[1]
    rows = _cells(text, "residual-table")
    assert (rows[1]["rms before"], rows[1]["rms after"], rows[1]["max |after|"]) == ("0", "0", "0")


def test_a_solution_without_noise_estimates_has_no_noise_in_use():
    """The report of a client's solution that carries no noise estimates (the Delta 4 stages)."""
    from types import SimpleNamespace

    from identification.report.report_page import _noise_in_use

    assert _noise_in_use(SimpleNamespace()) == ""


def test_the_residual_table_counts_and_its_histograms_scale():
    before = [3.0, -4.0, 0.0, 12.0]
    after = [0.1, -0.2, 0.4, math.nan, math.inf]
    text = render_report({"title": "t", "parameters": [], "residuals": [
        {"name": "tracker (point)", "unit": "mm", "before": before, "after": after, "poses": 2, "rows": 4},
        {"name": "tracker (point)", "unit": "mm", "before": [1.0], "after": [0.0]}]})
    first, second = _cells(text, "residual-table")
    finite = np.array([0.1, -0.2, 0.4])
    assert first == {"file": "tracker (point)", "unit": "mm", "poses": "2", "rows": "4", "residuals": "5",
                     "rms before": f"{math.sqrt(np.mean(np.square(before))):.4g}",
                     "rms after": "nan", "max |after|": "nan"}
    assert (second["poses"], second["rows"], second["rms after"], second["max |after|"]) == ("-", "-", "0", "0")
    page = _page(text)
    svgs = list(page.iter("svg"))
    assert [s.attrs["aria-label"] for s in svgs] == ["tracker (point), mm: before", "tracker (point), mm: after",
                                                     "tracker (point), mm: before'", "tracker (point), mm: after'"]
    # the non-finite residuals are left out of the histogram, drawn on +-max|value|
    drawn = svgs[1]
    assert drawn.attrs["data-residuals"] == "3" and drawn.attrs["data-bins"] == "10"
    bars = list(drawn.iter("rect"))
    counts = [int(r.attrs["data-count"]) for r in bars]
    assert counts == np.histogram(finite, bins=10, range=(-0.4, 0.4))[0].tolist()
    assert float(bars[0].attrs["data-low"]) == pytest.approx(-0.4) and float(bars[-1].attrs["data-high"]) == 0.4
    # each bar's height is its count over the tallest's, the tallest the plot's height; bars side by side
    heights = [float(r.attrs["height"]) for r in bars]
    tallest = max(heights)
    assert heights == pytest.approx([tallest * c / max(counts) for c in counts], abs=0.01)
    lefts = [float(r.attrs["x"]) for r in bars]
    assert np.diff(lefts) == pytest.approx([lefts[1] - lefts[0]] * 9, abs=0.011)
    for r in bars:
        assert float(r.attrs["y"]) + float(r.attrs["height"]) == pytest.approx(22 + tallest, abs=0.011)
    labels = [t.text() for t in drawn.iter("text")]
    assert "-0.4" in labels and "0.4" in labels and "0" in labels and str(max(counts)) in labels
    # the plot inside the picture: bars side by side from the axis's left end to its right end, 1 px apart
    width, height = float(drawn.attrs["width"]), float(drawn.attrs["height"])
    assert drawn.attrs["viewbox"] == f"0 0 {drawn.attrs['width']} {drawn.attrs['height']}"
    (axis,) = list(drawn.iter("line"))
    x1, x2, y_axis = float(axis.attrs["x1"]), float(axis.attrs["x2"]), float(axis.attrs["y1"])
    assert 0.0 < x1 < x2 < width and 0.0 < y_axis < height and axis.attrs["y2"] == axis.attrs["y1"]
    step = (x2 - x1) / len(bars)
    for i, r in enumerate(bars):
        assert float(r.attrs["x"]) == pytest.approx(x1 + i * step, abs=0.011)
        assert float(r.attrs["width"]) == pytest.approx(step - 1.0, abs=0.011)
        assert float(r.attrs["y"]) + float(r.attrs["height"]) == pytest.approx(y_axis, abs=0.011)
        low, high = float(r.attrs["data-low"]), float(r.attrs["data-high"])
        assert r.iter("title").__next__().text() == f"{r.attrs['data-count']} in [{low:.4g}, {high:.4g}) mm"
    assert min(float(r.attrs["y"]) for r in bars) > 0.0
    texts = {t.text(): t for t in drawn.iter("text")}
    for text, x in (("-0.4", x1), ("0", (x1 + x2) / 2), ("0.4", x2)):
        assert float(texts[text].attrs["x"]) == pytest.approx(x, abs=0.06) and float(texts[text].attrs["y"]) > y_axis
    axis_title = texts["residual, mm"]
    assert float(axis_title.attrs["x"]) == pytest.approx((x1 + x2) / 2, abs=0.06)
    assert y_axis < float(axis_title.attrs["y"]) <= height
    count_label = texts[str(max(counts))]
    assert float(count_label.attrs["x"]) < x1 and float(count_label.attrs["y"]) < y_axis / 2
    # all zero: a scale of one unit
    flat = _page(render_report({"title": "t", "parameters": [], "residuals": [
        {"name": "f", "unit": "deg", "before": [0.0, 0.0], "after": [0.0, 0.0]}]}))
    bars = list(next(flat.iter("svg")).iter("rect"))
    assert float(bars[0].attrs["data-low"]) == -1.0 and sum(int(r.attrs["data-count"]) for r in bars) == 2


def test_the_misfit_noise_held_out_cross_validation_and_selection_tables():
    text = render_report({
        "title": "t", "parameters": [],
        "misfit": [{"name": "all files", "statistic": 123.456, "dof": 100, "p_value": 0.0456, "passed": True,
                    "detail": "tracker 0.05 mm"},
                   {"name": "camera", "statistic": 5.0, "dof": 2, "p_value": 0.08, "passed": False}],
        "noise": [{"name": "tracker (mm per coordinate)", "stated": 0.05, "estimated": 0.05123, "used": 0.05,
                   "dof": 33.25, "source": "stated"},
                  {"name": "camera (deg per angle)", "stated": None, "estimated": 0.0211, "used": 0.0211,
                   "dof": 12.0, "source": "estimated"}],
        "validation": {"poses": 3, "fitted_poses": 9, "verdict": "held-out check: better",
                       "rows": {"tracker": 3, "camera": 3},
                       "nominal": {"tracker": {"rms_mm": 1.5}, "camera": {"rms_mm": 2.5, "rms_deg": 0.25}},
                       "calibrated": {"tracker": {"rms_mm": 0.05, "max_mm": 0.09},
                                      "camera": {"rms_mm": 0.1, "max_mm": 0.2, "rms_deg": 0.02, "max_deg": 0.04}}},
        "cross_validation": {"folds": 4, "poses": 12, "rows": 24, "rms_noise_units": 1.0512, "se_noise_units": 0.0567,
                             "fold_rms_noise_units": [0.9, 1.1, 1.05, 1.2],
                             "rms": {"tracker": {"rms_mm": 0.051}, "camera": {"rms_mm": 0.11, "rms_deg": 0.021}}},
        "selection": {"folds": 4, "recommended": "offsets", "candidates": [
            {"name": "identify", "identify": ["base", "geometry"], "n_parameters": 20, "fit_rms_mm": 0.04,
             "cv_rms_mm": 0.07, "cv_se_mm": 0.012},
            {"name": "offsets", "identify": ["base"], "n_parameters": 8, "fit_rms_mm": 0.05, "cv_rms_mm": None,
             "cv_se_mm": None}]},
    })
    misfit = _cells(text, "misfit-table")
    assert misfit[0] == {"residuals": "all files", "chi-square": "123.5", "dof": "100", "p-value": "0.0456",
                         "verdict": "passes", "noise assumed": "tracker 0.05 mm"}
    assert misfit[1]["verdict"] == "FAILS"
    noise = _cells(text, "noise-table")
    assert noise[0] == {"noise": "tracker (mm per coordinate)", "stated": "0.0500", "estimated": "0.05123",
                        "used": "0.05", "dof": "33.2", "source": "stated"}
    assert (noise[1]["stated"], noise[1]["dof"]) == ("-", "12.0")
    held = _cells(text, "held-out-table")
    assert held == [
        {"file": "tracker", "unit": "mm", "held-out rows": "3", "rms nominal": "1.5", "rms calibrated": "0.05",
         "max calibrated": "0.09"},
        {"file": "camera", "unit": "mm", "held-out rows": "3", "rms nominal": "2.5", "rms calibrated": "0.1",
         "max calibrated": "0.2"},
        {"file": "camera", "unit": "deg", "held-out rows": "3", "rms nominal": "0.25", "rms calibrated": "0.02",
         "max calibrated": "0.04"}]
    assert "3 poses held out of the fit (their rows in every file) and predicted, 9 fitted. Held-out check" in text
    cv = _cells(text, "cross-validation-table")
    assert [(r["file"], r["unit"], r["held-out rms"]) for r in cv] == [
        ("tracker", "mm", "0.051"), ("camera", "mm", "0.11"), ("camera", "deg", "0.021")]
    assert ("4 folds of 12 poses (24 rows)" in text and "Held-out rms 1.05 &plusmn; 0.057 times" in text
            and "per fold: 0.9, 1.1, 1.05, 1.2" in text)
    selection = _cells(text, "selection-table")
    assert selection[0] == {"candidate": "identify", "parameters": "20", "fit rms mm": "0.0400",
                            "held-out rms mm": "0.0700 ± 0.01", "keys and groups": "base, geometry"}
    assert selection[1]["candidate"] == "offsets (recommended)" and selection[1]["held-out rms mm"] == "- ± -"
    page = _page(text)
    marked = [r for r in page.by_id("selection-table").iter("tr") if r.attrs.get("class") == "recommended"]
    assert len(marked) == 1 and "offsets" in marked[0].text()


def test_the_verdict_and_source_cells_are_marked_and_the_sentences_listed():
    text = render_report({
        "title": "t", "parameters": [{"key": "a_mm", "value": 1.0, "std": 0.1}],
        "misfit": [{"name": "ok", "statistic": 1.0, "dof": 1, "p_value": 0.3, "passed": True},
                   {"name": "bad", "statistic": 90.0, "dof": 1, "p_value": 1e-9, "passed": False}],
        "noise": [{"name": "kept", "stated": 0.1, "estimated": 0.1, "used": 0.1, "dof": 5.0, "source": "stated"},
                  {"name": "replaced", "stated": 0.1, "estimated": 0.5, "used": 0.5, "dof": 5.0,
                   "source": "estimate (stated rejected)"}],
        "held_out": ["three poses predicted WORSE"],
        "cross_validation": {"folds": 2, "poses": 4, "rows": 4, "rms_noise_units": 1.0, "se_noise_units": 0.1,
                             "rms": {}},
        "bootstrap": {"poses": 4},
    })
    page = _page(text)
    verdicts = [c.attrs.get("class") for c in page.by_id("misfit-table").iter("td") if c.text() in ("passes", "FAILS")]
    assert verdicts == ["ok", "fail"]
    sources = [c.attrs.get("class") for c in page.by_id("noise-table").iter("td")
               if c.text() in ("stated", "estimate (stated rejected)")]
    assert sources == ["ok", "fail"]
    assert [li.text() for li in page.by_id("held-out").parent.iter("li")] == ["three poses predicted WORSE"]
    assert "held-out-table" not in text and "per fold" not in text
    assert "bootstrap 95 % interval" not in _cells(text, "parameter-table")[0]
    without_counts = render_report({"title": "t", "parameters": [{"key": "a_mm", "value": 1.0, "std": 0.1,
                                                                  "bootstrap": [0.9, 1.1]}], "bootstrap": {}})
    assert "Bootstrap: refits on poses drawn with replacement;" in without_counts
    no_failures = render_report({"title": "t", "parameters": [{"key": "a_mm", "value": 1.0, "std": 0.1,
                                                               "bootstrap": [0.9, 1.1]}],
                                 "bootstrap": {"resamples": 10, "poses": 5}})
    assert "10 refits on 5 poses drawn with replacement (0 failed)" in no_failures


def test_a_dropped_keys_combination_is_written_largest_first():
    from identification.report.report_page import _absorbed

    assert _absorbed({"a_mm": 0.5, "b_deg": -2.0, "c": 1.0}) == "-2 b_deg +1 c +0.5 a_mm"
    assert _absorbed({}) == "nothing: it has no effect on these data"


def test_a_misfit_row_is_the_tests_verdict():
    from identification.fit import chi_square_test

    assert Z_95 == pytest.approx(statistics.NormalDist().inv_cdf(0.975), rel=1e-15)

    test = chi_square_test(50.0, 20)
    row = MisfitTest.of("all", test, "tracker 0.05 mm")
    assert row == MisfitTest("all", 50.0, 20, test.p_value, False, "tracker 0.05 mm")
    assert MisfitTest.of("all", chi_square_test(20.0, 20)).passed


# ---- the report of a calibration.toml project's solution ----------------------------------------------------


def _ur5_solution(robot, stated=True):
    """A UR5 with a tracker and a camera: a prior, a bound the estimate ends on, a dropped key."""
    from dataclasses import replace

    from delta_pin import ClosedChainKinematics, robot_parameters, to_si
    from identification.measurements import PointMeasurement, PoseMeasurement
    from identification.project.measurement_files import MeasurementData
    from identification.project.problem import CalibrationProblem

    keys = ("d_z_mm", "shoulder_lift_joint_off_deg", "elbow_joint_off_deg", "shoulder_pan_joint_off_deg",
            "delta_z_deg")
    truth = {"d_z_mm": 0.4, "shoulder_lift_joint_off_deg": 0.2, "elbow_joint_off_deg": -0.3,
             "wrist_1_joint_off_deg": 0.5}
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, (*keys, "wrist_1_joint_off_deg")))
    rng = np.random.default_rng(4)
    q = rng.uniform(-math.pi, math.pi, (10, 6))
    tracker = PointMeasurement("tracker", "tool0", (0.05, 0.0, 0.1), noise_mm=0.05)
    camera = PoseMeasurement("camera", "tool0", noise_mm=0.1, noise_deg=0.02 if stated else None)
    kinematics.set_parameters(to_si(truth))
    readings = {tracker.name: [], camera.name: []}
    for row in q:
        kinematics.solve(row)
        for m in (tracker, camera):
            readings[m.name].append(m.reading(kinematics, np.zeros(3)))
    kinematics.set_parameters({})
    data = []
    for m, sigma in ((tracker, [0.05e-3] * 3), (camera, [0.1e-3] * 3 + [math.radians(0.02)] * 3)):
        observed = np.array(readings[m.name]) + rng.normal(size=(10, len(sigma))) * sigma
        data.append(MeasurementData(m, q, observed, f"{m.name}.csv", tuple(range(2, 12))))
    prior = {"d_z_mm": (0.3e-3, 0.2e-3)}
    bounds = {"shoulder_pan_joint_off_deg": (0.0, math.radians(1.0))}
    known = {"wrist_1_joint_off_deg": math.radians(0.5)}
    kinematics = ClosedChainKinematics(robot, robot_parameters(robot, (*keys, *known)))
    problem = CalibrationProblem(kinematics, data, keys, known, prior, bounds, "ur5.toml")
    solution = problem.solve(drop_unobservable=True)
    boot = {"resamples": 3, "failed": 0, "poses": 10, "rows": 20, "std": {"d_z_mm": 0.01},
            "interval_95": {"d_z_mm": [0.38, 0.42]}}
    validation = replace(solution, bootstrap=boot)
    return validation


@pytest.fixture(scope="module")
def ur5_solutions(ur5_robot):
    return _ur5_solution(ur5_robot), _ur5_solution(ur5_robot, stated=False)


def test_the_report_data_of_a_project_holds_the_solutions_figures(ur5_solutions):
    from delta_pin import unit_scale

    solution, _ = ur5_solutions
    fit = solution.fit
    assert [c.key for c in solution.dropped] == ["delta_z_deg"] and fit.on_bound == ("shoulder_pan_joint_off_deg",)
    data = project_report_data(solution, title="UR5")
    assert data.title == "UR5"
    import importlib.util

    if importlib.util.find_spec("meshcat"):  # the viewer's extra: the page carries the 3D scene
        assert data.scene_html and "<" in data.scene_html
    rows = {p.key: p for p in data.parameters}
    assert list(rows)[:len(fit.keys)] == list(fit.keys)
    for k in fit.keys:
        assert (rows[k].value, rows[k].std) == (fit.estimates[k], fit.std[k])
    assert rows["d_z_mm"].bootstrap == (0.38, 0.42) and rows["d_z_mm"].bootstrap_std == 0.01
    assert rows["shoulder_lift_joint_off_deg"].bootstrap is None and rows["shoulder_lift_joint_off_deg"].bootstrap_std is None
    assert rows["d_z_mm"].note == "prior 0.3 +- 0.2"
    assert rows["shoulder_pan_joint_off_deg"].note == "on its bound: the std is not meaningful"
    assert rows["shoulder_lift_joint_off_deg"].note == ""
    dropped = solution.dropped[0]
    assert rows["delta_z_deg"] == ParameterRow(
        "delta_z_deg", 0.0, dropped=" ".join(f"{v:+.4g} {k}" for k, v in sorted(
            dropped.absorbed_by.items(), key=lambda kv: -abs(kv[1]))), note="held at 0")
    assert rows["wrist_1_joint_off_deg"] == ParameterRow("wrist_1_joint_off_deg", pytest.approx(0.5),
                                                         note="known: held at this value")
    # a dropped key held at a value other than 0 is shown in its unit
    import copy
    from dataclasses import replace

    held = replace(solution, problem=copy.copy(solution.problem))
    held.problem.known = {**solution.problem.known, "delta_z_deg": math.radians(0.25)}
    row = {p.key: p for p in project_report_data(held).parameters}["delta_z_deg"]
    assert (row.value, row.note) == (pytest.approx(0.25), "held at 0.25")
    # the residuals per file and unit, in mm and deg, with the file's poses and rows
    assert [(r.name, r.unit, r.poses, r.rows) for r in data.residuals] == [
        ("tracker (point)", "mm", 10, 10), ("camera (pose)", "mm", 10, 10), ("camera (pose)", "deg", 10, 10)]
    np.testing.assert_allclose(data.residuals[0].after, (solution.after[0] / 1e-3).ravel(), rtol=1e-12)
    np.testing.assert_allclose(data.residuals[1].before, (solution.before[1][:, :3] / 1e-3).ravel(), rtol=1e-12)
    np.testing.assert_allclose(data.residuals[2].after, np.degrees(solution.after[1][:, 3:]).ravel(), rtol=1e-12)
    # every noise stated: the fit's one chi-square test, naming the noise in use
    test = fit.chi_square_test
    assert data.misfit == (MisfitTest("all files, weighted by their stated noise", test.statistic, test.dof,
                                      test.p_value, test.passed,
                                      "tracker 0.05 mm per coordinate (stated); camera 0.1 mm per coordinate "
                                      "(stated); camera 0.02 deg per angle (stated)"),)
    assert data.noise[0] == NoiseRow("tracker (mm per coordinate)", 0.05, solution.noise[0].estimated, 0.05,
                                     solution.noise[0].dof, "stated")
    assert data.correlation_keys == fit.keys
    np.testing.assert_allclose(np.array(data.correlation), fit.correlation)
    assert data.singular_values == {"all measurements": fit.singular_values.tolist()}
    assert data.unobservable[0] == dropped.describe() + " (dropped)"
    assert all("separate" in w or "correlated" in w for w in data.unobservable[1:])
    assert not set(data.warnings) & set(data.unobservable)
    assert data.bootstrap == solution.bootstrap and data.validation is None and data.selection is None
    assert data.facts == {"project": "ur5.toml", "robot": str(solution.problem.kinematics.robot.source),
                          "measurements": "tracker: 10 rows, camera: 10 rows", "poses": "10 fitted",
                          "fit": f"{fit.n_observations} residuals, {len(fit.keys)} parameters, condition number "
                                 f"{fit.condition_number:.3g}"}
    assert unit_scale("d_z_mm") == 1e-3


def test_without_every_noise_stated_each_stated_one_is_tested_on_its_own(ur5_solutions):
    _, solution = ur5_solutions
    assert solution.fit.chi_square_test is None
    data = project_report_data(solution)
    stated = [e for e in solution.noise if e.component.stated is not None]
    assert len(stated) == 2
    assert data.misfit == tuple(MisfitTest(
        f"{e.component.name} ({e.component.unit} {e.component.per})", (e.estimated / e.component.stated) ** 2 * e.dof,
        int(round(e.dof)), e.p_above, not e.rejected,
        f"stated {e.component.stated:g} {e.component.unit} {e.component.per}; the residuals say {e.estimated:.3g} "
        f"{e.component.unit}") for e in stated)
    assert [n.source for n in data.noise] == ["stated", "stated", "estimated"]
    assert [n.stated for n in data.noise] == [0.05, 0.1, None]


def test_warnings_are_split_into_what_the_data_cannot_separate_and_the_rest(ur5_solutions):
    from dataclasses import replace

    solution, _ = ur5_solutions
    extra = ("u_mm cannot be separated from the identified parameters", "a_mm and b_mm are strongly correlated",
             "3 outlying measurement(s)")
    data = project_report_data(replace(solution, warnings=solution.warnings + extra, bootstrap=None))
    assert data.unobservable[-2:] == extra[:2] and extra[2] not in data.unobservable
    assert data.warnings == tuple(w for w in solution.warnings + extra if w not in data.unobservable)
    assert extra[2] in data.warnings
    assert all(p.bootstrap is None and p.bootstrap_std is None for p in data.parameters) and data.bootstrap is None


def test_the_report_data_of_a_validated_and_selected_calibration(ur5_solutions):
    from dataclasses import replace

    from identification.project.problem import Validation

    solution, _ = ur5_solutions
    validation = Validation({"tracker": 3, "camera": 3}, {}, {}, 10.0, 4.0, poses=3, fitted_poses=7)
    cv = {"folds": 3, "poses": 10, "rows": 20, "rms": {}, "rms_noise_units": 1.0, "fold_rms_noise_units": [1.0],
          "se_noise_units": 0.1}
    selection = type("Selection", (), {"to_dict": lambda self: {"recommended": "x", "candidates": [], "folds": 3}})()
    data = project_report_data(replace(solution, validation=validation, cross_validation=cv),
                               project=type("P", (), {"path": "ur5_project.toml"})(), selection=selection)
    assert data.validation == validation.to_dict() and data.cross_validation == cv
    assert data.selection == {"recommended": "x", "candidates": [], "folds": 3}
    assert data.facts["poses"] == "10 fitted, 3 held out (--validate)" and data.facts["project"] == "ur5_project.toml"
    assert data.title == "Calibration report"
