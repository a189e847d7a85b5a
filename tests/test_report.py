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
from identification.report.report_page import ReportData, render_report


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
