"""The calibration report: one self-contained page, its contents checked in chromium, offline."""

from __future__ import annotations

import base64
import html
import json
import math
import re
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


def _table_rows(text: str, table_id: str) -> list[list[str]]:
    table = re.search(rf"<table[^>]*id='{table_id}'[^>]*>(.*?)</table>", text, re.S).group(1)
    rows = re.findall(r"<tr>(.*?)</tr>", table, re.S)
    return [[html.unescape(re.sub("<[^>]+>", "", c)) for c in re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", r, re.S)]
            for r in rows]


def test_report_holds_the_results_numbers_and_nothing_external(demo):
    path, result = demo
    text = path.read_text()
    rows = {r[0]: r for r in _table_rows(text, "parameter-table")[1:]}
    truth = json.loads((path.parent / "campaign" / "truth.json").read_text())
    for key, value in result["parameters"].items():
        # columns: parameter, true, identified, std, bound, error
        assert float(rows[key][2]) == pytest.approx(value, abs=5e-5), key
        assert float(rows[key][3]) == pytest.approx(result["std"][key], abs=5e-5), key
        assert float(rows[key][1]) == pytest.approx(truth.get(key, 0.0), abs=5e-4), key
        assert float(rows[key][4]) > 0.0, key  # the Cramer-Rao bound, from the demo's stated noise
    # the heat map is the fit's correlation matrix, stage by stage
    heat = _table_rows(text, "correlation-heatmap")[1:]
    plane = result["stages"]["plane"]["correlation"]
    for i in range(len(plane["keys"])):
        for j in range(len(plane["keys"])):
            assert float(heat[i][1 + j]) == pytest.approx(plane["matrix"][i][j], abs=0.006)
    # residual RMS after the fit is the fit's own, in mm
    residual = {r[0]: r for r in _table_rows(text, "residual-table")[1:]}
    plane_rms_mm = result["stages"]["plane"]["residual_rms"] * 1e3
    assert float(residual["plane (stage 1), per knot"][3]) == pytest.approx(plane_rms_mm, rel=1e-3)
    # the misfit tests are result.json's: the same statistics, and the verdict its checks give
    misfit = _table_rows(text, "misfit-table")[1:]
    assert [m[0] for m in misfit] == ["stage 1 (plane)", "stage 1 (plane), visit spreads", "stage 2 (edges)"]
    recorded = [result["misfit"]["plane"]["residuals"], result["misfit"]["plane"]["spreads"],
                result["misfit"]["edges"]["residuals"]]
    for row, test in zip(misfit, recorded):
        assert float(row[1]) == pytest.approx(test["chi_square"], rel=1e-3) and int(row[2]) == test["dof"]
        assert row[4] == "passes"
    assert not result["checks"]
    # nothing loaded from elsewhere: no src or href to a server (the embedded scene is escaped
    # inside srcdoc; chromium checks it offline below)
    assert not re.search(r"(?:src|href)\s*=\s*['\"](?:https?:)?//", text)
    images = re.findall(r"src='data:image/png;base64,([^']+)'", text)
    assert len(images) == 3
    assert all(base64.b64decode(i)[:8] == b"\x89PNG\r\n\x1a\n" for i in images)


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


def test_project_report_of_any_robot_holds_the_solutions_numbers(tmp_path, ur5_urdf):
    import shutil
    import subprocess
    import sys

    from identification.project.project_file import load_project
    from identification.report.report_page import project_report

    folder = tmp_path / "ur5"
    shutil.copytree(Path(__file__).parents[1] / "examples" / "ur5", folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py")], check=True, capture_output=True)
    project = load_project(folder / "tracker.toml")
    solution = project.problem().solve(drop_unobservable=True)
    text = project_report(solution, project)
    rows = {r[0]: r for r in _table_rows(text, "parameter-table")[1:]}
    for key in solution.fit.keys:
        assert float(rows[key][1]) == pytest.approx(solution.parameters[key], abs=5e-5), key
        assert float(rows[key][2]) == pytest.approx(solution.std[key], abs=5e-5), key
    misfit = _table_rows(text, "misfit-table")[1]
    assert float(misfit[1]) == pytest.approx(solution.fit.chi_square, rel=1e-3)
    assert any("shoulder_pan_joint_off_deg" in item for item in re.findall(r"<li>(.*?)</li>", text))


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
    misfit = {m[0]: m for m in _table_rows(text, "misfit-table")[1:]}
    assert f"std {stated.sensor_noise * 1e3:.3g} mm" in misfit["stage 1 (plane)"][5]
    assert misfit["stage 1 (plane)"][4] == "passes"
    assert "id='scene-frame'" in text
