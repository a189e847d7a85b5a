"""Render the demo campaign and the demo's report in headless chromium: ``docs/demo_campaign.png``
and ``docs/report.png``.

The demo campaign: the paper's set-up (``paper_setup``) simulated noise-free under the truth of
the end-to-end example, drawn under the nominal parameters, so the rays' colours show the
misfit the calibration removes (blue 0 mm to red 2 mm and above, see
``identification.delta4.view``).

The campaign is framed so the whole robot shows (base, three arms and forearms, the plane and the
cylinders). The report is the one ``delta-calib demo --report`` writes, shot at its top.

Run: ``PYTHONPATH=. python examples/screenshot_demo.py [--out docs/demo_campaign.png]
[--report-out docs/report.png]``.
Needs playwright and a chromium (``apt-get install -y chromium``).
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from delta_pin import to_si
from delta_pin.robots import DeltaGeometry, load_robot
from identification.delta4.noise_models import NoiseModel
from identification.delta4.procedure import calibration_kinematics
from identification.delta4.protocols import DeltaCommandPlanner
from identification.delta4.report import WHOLE_ROBOT_VIEW_JS
from identification.delta4.setup import paper_setup
from identification.delta4.simulator import simulate_edges, simulate_plane
from identification.delta4.view import write_campaign_html

TRUTH = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "delta_z_deg": -1.0, "d_x_mm": 2.0, "d_y_mm": -5.0,
    "d_z_mm": -1.0, "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
}
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1000, "height": 700}
REPORT_VIEWPORT = {"width": 1100, "height": 1300}


def demo_campaign():
    """The paper's set-up and its noise-free readings under ``TRUTH``."""
    setup = paper_setup()
    robot = load_robot(setup.robot)
    true = calibration_kinematics(robot, setup)
    true.set_parameters(to_si(TRUTH))
    rng = np.random.default_rng(0)
    plane = simulate_plane(true, setup, DeltaCommandPlanner(DeltaGeometry()), rng, NoiseModel(0.0))
    # After stage 1 the controller compensates tilt, height and offsets so the sweep passes
    # over the cylinders.
    tilt = pin.rpy.rpyToMatrix(*np.radians([TRUTH["delta_x_deg"], TRUTH["delta_y_deg"], 0.0]))
    offsets = tuple(np.radians([TRUTH[f"theta{i}_off_deg"] for i in (1, 2, 3)]))
    planner = DeltaCommandPlanner(DeltaGeometry(), (0.0, 0.0, TRUTH["d_z_mm"] * 1e-3), tuple(map(tuple, tilt)), offsets)
    edges = simulate_edges(true, setup, planner, rng, NoiseModel(0.0))
    return setup, plane, edges


def _chromium() -> str:
    for candidate in ("/usr/lib/chromium/chromium", shutil.which("chromium")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    sys.exit("chromium not found (apt-get install -y chromium)")


def _quantized_png(png: bytes, path: Path) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    # full colour: a palette of the gradient background turns the rays' red and the cylinders'
    # magenta into other colours
    Image.open(io.BytesIO(png)).convert("RGB").save(path, optimize=True)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    docs = Path(__file__).parents[1] / "docs"
    parser.add_argument("--out", type=Path, default=docs / "demo_campaign.png")
    parser.add_argument("--report-out", type=Path, default=docs / "report.png")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    from identification.cli import main as delta_calib

    setup, plane, edges = demo_campaign()
    with tempfile.TemporaryDirectory() as folder:
        page_path = write_campaign_html(setup, plane, edges, None, Path(folder) / "campaign.html")
        report_path = Path(folder) / "report.html"
        if delta_calib(["demo", "--quiet", "--report", str(report_path)]) != 0:
            sys.exit("delta-calib demo --report failed")
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=_chromium(), args=CHROMIUM_FLAGS)
            try:
                page = browser.new_page(viewport=VIEWPORT)
                page.goto(page_path.as_uri())
                page.wait_for_function(
                    "() => { let n = 0; window.viewer.scene.traverse(o => { if (o.isLineSegments) n++; });"
                    " return n >= 3; }",
                    timeout=30_000,
                )
                # the page's own camera is close; frame the whole robot
                page.evaluate(WHOLE_ROBOT_VIEW_JS)
                page.wait_for_timeout(800)
                campaign_png = page.screenshot()
                page = browser.new_page(viewport=REPORT_VIEWPORT)
                page.goto(report_path.resolve().as_uri())
                page.wait_for_timeout(1000)
                report_png = page.screenshot()
            finally:
                browser.close()
    _quantized_png(campaign_png, args.out)
    _quantized_png(report_png, args.report_out)


if __name__ == "__main__":
    main()
