"""Fixtures and helpers shared by the test modules.

- :func:`require` / :func:`missing`: an optional test dependency that is absent skips the test
  locally but *fails* it when the environment variable ``CI`` is set, so CI never goes green by
  skipping (``.ci/run`` sets ``CI`` and runs pytest with ``-rs``).
- :func:`ur5_urdf_path` and the ``ur5_urdf`` / ``ur5_robot`` / ``robots_share`` fixtures: the UR5 of
  example-robot-data, which installs beside pinocchio under ``cmeel.prefix/share`` (``ur5_robot``
  is loaded once per process); :func:`example_with_data`: an example folder with its generated data.
- :func:`rot_x`, :func:`rot_y`, :func:`rot_z`: elementary rotations written out.
- :func:`small_setup`, :func:`simulate_campaign` and the ``delta_robot`` fixture: a simulated
  Delta campaign of a known truth, as ``delta-calib simulate`` runs it.

Test modules import the helpers with ``from conftest import ...`` (pytest puts ``tests/`` on
``sys.path``); no test module imports another test module.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import math
import os
import shutil
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

# ---- optional test dependencies ------------------------------------------------------------


def in_ci() -> bool:
    """Whether the suite runs in CI (the ``CI`` environment variable is set and not empty)."""
    return bool(os.environ.get("CI"))


def missing(message: str) -> None:
    """A test dependency is missing: skip locally, fail in CI (never returns)."""
    if in_ci():
        pytest.fail(f"CI: {message}", pytrace=False)
    pytest.skip(message, allow_module_level=True)


def require(module: str, install: str | None = None) -> ModuleType:
    """Import an optional test dependency, or skip (locally) / fail (CI) naming the install.

    Args:
        module: Dotted module name (``playwright.sync_api``).
        install: The install command to print (default: ``pip install <top-level package>``).
    """
    try:
        return importlib.import_module(module)
    except ImportError as err:
        command = install or f'pip install "{module.split(".")[0]}"'
        missing(f"test dependency {module} is not installed ({command}): {err}")
        raise  # unreachable: missing() raises


def chromium_executable() -> str:
    """Path of a chromium binary for the browser tests (Debian's first)."""
    for candidate in ("/usr/lib/chromium/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    missing("chromium not found (apt-get install -y chromium)")
    raise AssertionError("unreachable")


#: Flags for headless chromium with WebGL through SwiftShader.
CHROMIUM_FLAGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
)


def count_colour(png: bytes, rgb: tuple[float, float, float]) -> int:
    """Pixels of a PNG whose hue is that of ``rgb``: shading changes brightness, not which
    channels dominate."""
    import io

    image = require("PIL.Image", "pip install pillow")
    img = np.asarray(image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    target = np.asarray(rgb)
    high, low = target > 0.5, target <= 0.5
    bright = img[..., high].min(axis=-1)
    dark = img[..., low].max(axis=-1)
    return int(np.count_nonzero((bright > 80) & (dark < 0.5 * bright)))


# ---- the UR5 of example-robot-data ---------------------------------------------------------

UR5_RELATIVE = Path("example-robot-data/robots/ur_description/urdf/ur5_robot.urdf")


def robots_share_path() -> Path | None:
    """The ``share`` folder holding ``example-robot-data``, or None if it is not installed."""
    import pinocchio as pin

    candidates = [Path(folder) / "cmeel.prefix" / "share" for folder in sys.path if folder]
    candidates.append(Path(pin.__file__).resolve().parents[4] / "share")
    for share in candidates:
        if (share / UR5_RELATIVE).is_file():
            return share
    return None


def ur5_urdf_path() -> Path:
    """The UR5 URDF of example-robot-data; skips (locally) or fails (CI) when it is absent."""
    share = robots_share_path()
    if share is None:
        missing(f"{UR5_RELATIVE} not found under cmeel.prefix/share (pip install example-robot-data)")
    return share / UR5_RELATIVE


@pytest.fixture(scope="session")
def ur5_urdf() -> Path:
    """Path of the UR5 URDF (example-robot-data)."""
    return ur5_urdf_path()


@functools.cache
def _generated_example(name: str) -> Path:
    """``examples/<name>`` with its data generated, once per process, in a folder of its own."""
    import atexit
    import subprocess
    import tempfile

    root = Path(tempfile.mkdtemp(prefix=f"delta-pin-example-{name}-"))
    creator = os.getpid()
    # forked processes (a mutation run's) share the folder: only the one that made it removes it
    atexit.register(lambda: os.getpid() == creator and shutil.rmtree(root, ignore_errors=True))
    folder = root / name
    shutil.copytree(Path(__file__).resolve().parents[1] / "examples" / name, folder)
    subprocess.run([sys.executable, str(folder / "generate_data.py"), "--out", str(folder)], check=True,
                   capture_output=True)
    return folder


def example_with_data(name: str, destination: Path) -> Path:
    """A copy of ``examples/<name>`` with its generated data at ``destination`` (generated once per process)."""
    shutil.copytree(_generated_example(name), destination)
    return destination


@functools.cache
def _ur5_robot(path: Path):
    from delta_pin.robots import load_robot

    return load_robot(path)


@pytest.fixture(scope="session")
def ur5_robot(ur5_urdf: Path):
    """The UR5 robot model, loaded once per process (2 s): a mutation run's forks and the tests of
    every module share it (a RobotModel is frozen; tests build their own kinematics on it)."""
    return _ur5_robot(ur5_urdf)


@pytest.fixture(scope="session")
def robots_share(ur5_urdf: Path) -> Path:
    """The ``share`` folder to pass as ``package_dirs`` for the UR5's meshes."""
    return ur5_urdf.parents[len(UR5_RELATIVE.parts) - 1]


# ---- rotations -----------------------------------------------------------------------------


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` [rad] about x."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` [rad] about y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` [rad] about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---- a simulated Delta campaign ------------------------------------------------------------

#: Sensor range for noise-free recovery, [m]: recovery is not about the sensor's range.
WIDE_RANGE = (0.005, 0.095)


def small_setup(knots=(7, 7), samples=2, theta4=(0.0, math.pi), wide=True):
    """The paper's set-up with a smaller grid (knots per side, samples per visit, theta4 list)."""
    from identification.delta4.setup import paper_setup

    setup = paper_setup()
    grid = dataclasses.replace(setup.grid, knots=tuple(knots), samples=samples, theta4=tuple(theta4))
    return dataclasses.replace(setup, grid=grid, sensor_range=WIDE_RANGE if wide else setup.sensor_range)


def simulate_campaign(setup, robot, truth, seed=0, noise_mm=0.0, edge_noise_deg=0.0, edges=True, kind="uniform"):
    """The campaign of a truth (mm, deg) as ``delta-calib simulate`` runs it.

    Stage 1 is commanded by the nominal controller; stage 2's sweep by the controller that
    compensates the true stage-1 values (otherwise the spot misses the cylinders).

    Args:
        setup: The campaign set-up.
        robot: Its robot (:func:`identification.delta4.procedure.campaign_robot`).
        truth: True parameter values (mm, deg); missing keys are 0.
        seed: Seed of the noise generator.
        noise_mm: Amplitude of the distance noise, [mm] (``kind``'s amplitude).
        edge_noise_deg: Amplitude of the joint noise at the edge detections, [deg].
        edges: Also simulate stage 2.
        kind: Noise law, "uniform" (+-amplitude) or "gaussian" (amplitude = std).

    Returns:
        ``(true kinematics, plane readings, edge readings or None)``.
    """
    from delta_pin.calibration_parameters import to_si
    from identification.delta4.noise_models import NoiseModel
    from identification.delta4.plane_stage import PLANE_KEYS
    from identification.delta4.procedure import calibration_kinematics, campaign_planner
    from identification.delta4.simulator import simulate_edges, simulate_plane

    true = calibration_kinematics(robot, setup)
    true.set_parameters(to_si(truth))
    rng = np.random.default_rng(seed)
    plane = simulate_plane(true, setup, campaign_planner(setup, robot), rng, NoiseModel(noise_mm * 1e-3, kind))
    edge_readings = None
    if edges:
        stage1 = {k: truth.get(k, 0.0) for k in PLANE_KEYS}
        edge_readings = simulate_edges(
            true, setup, campaign_planner(setup, robot, stage1), rng,
            NoiseModel(math.radians(edge_noise_deg), kind),
        )
    return true, plane, edge_readings


@pytest.fixture(scope="session")
def delta_robot():
    """The paper's Delta 4 with its laser at the paper set-up's sensor offset."""
    from identification.delta4.procedure import campaign_robot
    from identification.delta4.setup import paper_setup

    return campaign_robot(paper_setup())
