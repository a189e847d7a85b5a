"""The simulation studies of the seed paper (section 6 and tables 1-2), by Monte Carlo.

Each study simulates campaigns of a robot with known errors (:mod:`.simulator`), identifies them
with the stages (:class:`PlaneStage`, :class:`EdgeStage`), and writes beside each other a CSV of
the identified means and spreads, a PNG plot, and the Cramer-Rao bound of the same design
(:mod:`.cramer_rao`) for comparison:

* ``sensor-location``: the paper's Fig. 5, sensor mounting errors ``d_xc``, ``delta_xc``,
  ``d_zc`` against the stage-1 estimates, with theta4 alone and with theta4 and theta4 + pi;
  also ``summary.txt``, what the study finds, checked against a first-principles prediction.
* ``grid-size``: M = 9 ... 256 knots (3x3 ... 16x16 over the setup's grid size).
* ``noise``: the paper's Fig. 6, reading noise 0 ... 0.5 mm for stage 1 and joint noise
  0 ... 0.5 deg for stage 2 (stage 1's values then held at the truth).
* ``tables``: the paper's tables 1 and 2 replayed, each row's nominal errors as the truth,
  beside the paper's experimental identified values; also ``tables.txt``.

Trials run through a :class:`concurrent.futures.Executor`: by default a
:class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes (default
``os.cpu_count()``). Any executor can be passed, for instance a dask cluster's::

    from dask.distributed import Client
    client = Client("scheduler-address:8786")     # or Client() for a local cluster
    run_study("noise", setup, "out", trials=200, executor=client.get_executor())

(the workers need this package importable), or, with the ``distributed`` extra, through
:func:`dask_executor`, which also closes what it opened (``delta-calib study --scheduler ADDRESS``
or ``--dask``). The trial functions are top-level and take plain
data (a frozen setup, dicts of mm/deg values, floats, seeds), so they pickle. Every trial draws
from its own ``numpy`` generator seeded by ``(seed, point, trial)``: results do not depend on
the executor or the order of completion. The fits start from the truth to save evaluations; the
least-squares minimum they reach does not depend on the start.
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import ctypes
import importlib
import io
import math
import os
import signal
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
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
    with_grid,
)
from identification.delta4.edge_stage import EDGE_KEYS, EdgeStage
from identification.delta4.laser import LaserSensor
from identification.delta4.noise_models import NoiseModel
from identification.delta4.plane_stage import PLANE_KEYS, PlaneStage, group_plane_readings
from identification.delta4.setup import CampaignSetup
from identification.delta4.simulator import simulate_edges, simulate_plane
from identification.errors import IdentificationError
from identification.outputs.atomic_output import OutputSet, made_folder

__all__ = [
    "DEFAULT_TRIALS",
    "PAPER_ITEMS",
    "PAPER_NOISE",
    "PAPER_TABLE_1",
    "PAPER_TABLE_2",
    "PAPER_TRUTH_MM_DEG",
    "STUDIES",
    "collect_study",
    "dask_executor",
    "edge_trial",
    "plane_trial",
    "run_study",
    "two_stage_trial",
    "worker_pool",
]

DEFAULT_TRIALS = 20

#: The errors of the paper's simulations (section 6) for stage 1, and table 2's row 4 for stage 2.
PAPER_TRUTH_MM_DEG = {
    "delta_x_deg": 1.0, "delta_y_deg": -1.5, "d_z_mm": -1.0,
    "theta1_off_deg": -1.0, "theta2_off_deg": 1.5, "theta3_off_deg": -1.0,
    "d_x_mm": 2.0, "d_y_mm": -5.0, "delta_z_deg": -1.0,
}
#: The paper's reading noise: uniform +-0.1 mm on each distance.
PAPER_NOISE = NoiseModel(1e-4, "uniform")
#: Joint noise at the edge detections for the tables (the paper's bound of robustness is
#: +-0.25 deg; its experimental noise is not given): uniform +-0.1 deg.
TABLE_JOINT_NOISE = NoiseModel(math.radians(0.1), "uniform")

#: Table 1: M, nominal (delta_xP, delta_yP, theta1..3_off) and identified, deg. Row 1's
#: identified delta_yP (+1.11 for a nominal -1) has the wrong sign in the paper, a misprint or a
#: plane-versus-base sign convention; every other row keeps the sign.
PAPER_TABLE_1 = (
    (49, (0, -1, 0, 0, 0), (0.03, 1.11, 0.11, -0.18, 0.12)),
    (121, (-1, 0, 0, 0, 0), (-1.12, -0.05, 0.07, -0.13, 0.13)),
    (49, (1, 0, 0, 0, 0), (1.12, 0.12, 0.16, -0.14, 0.28)),
    (121, (0, 2, 0, 0, 0), (-0.17, 1.91, 0.12, -0.17, 0.23)),
    (121, (-2, 0, 0, 0, 0), (-2.07, -0.12, 0.26, -0.19, 0.27)),
    (121, (-0.5, 1, 0, 0, 0), (-0.41, 1.07, 0.09, 0.04, 0.22)),
    (121, (0, 0, 2, -1.5, -2), (-0.07, 0.12, 2.18, -1.39, -1.84)),
    (121, (0, 0, 2, 2, 0), (0.11, 0.07, 1.76, 1.82, 0.12)),
)
TABLE_1_KEYS = ("delta_x_deg", "delta_y_deg", "theta1_off_deg", "theta2_off_deg", "theta3_off_deg")
#: Table 2: nominal (d_xP mm, d_yP mm, delta_zP deg) and identified.
PAPER_TABLE_2 = (
    ((0, -1, 0), (0.13, -1.13, -0.05)),
    ((0, 2, 0), (0.06, 2.08, -0.04)),
    ((2, 3, 0), (2.16, 2.89, 0.00)),
    ((2, -5, -1), (2.07, -4.87, -0.96)),
    ((-2, -3, 0), (-1.86, -3.09, 0.02)),
    ((-3, 4, 1), (-3.07, 3.97, 1.16)),
    ((5, 3, 3), (4.95, 2.78, 2.82)),
    ((2, -1, 0), (1.87, -1.13, -0.03)),
    ((-5, -3, 0), (-5.20, -3.06, 0.07)),
    ((1, -1, 1), (0.82, -1.12, 1.01)),
)

Progress = Callable[[int, int], None]


# ---- trials: top-level, plain data in and out ---------------------------------------------


def _trial_kinematics(setup, truth_si):
    """This process's kinematics of the setup at the truth, with no warm start from an earlier
    trial: a trial's numbers do not depend on which trials its worker ran before."""
    kinematics = model_kinematics(setup)
    kinematics.forget_solutions()
    kinematics.set_parameters({k: v for k, v in truth_si.items() if v != 0.0})
    return kinematics


def _plane_estimates(setup, truth_si, noise, rng, knots, combine) -> dict[str, float]:
    kinematics = _trial_kinematics(setup, truth_si)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    readings = simulate_plane(kinematics, setup, nominal_planner(setup), rng, noise, sensor, knots)
    visits = group_plane_readings(readings.knot, readings.joints, readings.distance)
    stage = PlaneStage(kinematics, visits, setup.plane_height, PLANE_KEYS, {}, sensor, combine)
    return stage.solve([truth_si.get(k, 0.0) for k in PLANE_KEYS]).estimates


def _edge_estimates(setup, truth_si, joint_noise, rng, stage1_si) -> dict[str, float]:
    kinematics = _trial_kinematics(setup, truth_si)
    sensor = LaserSensor(range=tuple(setup.sensor_range))
    edges = simulate_edges(kinematics, setup, compensating_planner(setup, truth_si), rng, joint_noise, sensor)
    stage = EdgeStage(kinematics, edges.cylinder, edges.joints, setup.cylinders, EDGE_KEYS, stage1_si, sensor)
    return stage.solve([truth_si.get(k, 0.0) for k in EDGE_KEYS]).estimates


def plane_trial(
    setup: CampaignSetup, truth_mm_deg: Mapping[str, float], noise_amplitude: float, noise_kind: str,
    seed: Sequence[int], knots: np.ndarray | None = None, combine: str = "paper",
) -> dict[str, float] | None:
    """One stage-1 campaign: simulate, identify; the estimates (mm, deg), or None if it failed.

    Args:
        setup: The campaign.
        truth_mm_deg: True parameters, sensor errors included (mm, deg).
        noise_amplitude: Reading noise amplitude, [m].
        noise_kind: "uniform" or "gaussian".
        seed: Entropy of this trial's generator.
        knots: Explicit knots (M, 3) [m], or None for the grid.
        combine: Combination of a knot's theta4 visits.
    """
    try:
        return _plane_estimates(setup, to_si(truth_mm_deg), NoiseModel(noise_amplitude, noise_kind),
                                np.random.default_rng(list(seed)), knots, combine)
    except IdentificationError:
        return None


def edge_trial(
    setup: CampaignSetup, truth_mm_deg: Mapping[str, float], joint_noise_amplitude: float,
    noise_kind: str, seed: Sequence[int],
) -> dict[str, float] | None:
    """One stage-2 campaign with stage 1's values held at the truth; estimates or None.

    Args:
        joint_noise_amplitude: Noise amplitude on theta1..3 at each detection, [rad].
    """
    truth_si = to_si(truth_mm_deg)
    try:
        return _edge_estimates(setup, truth_si, NoiseModel(joint_noise_amplitude, noise_kind),
                               np.random.default_rng(list(seed)), {k: truth_si.get(k, 0.0) for k in PLANE_KEYS})
    except IdentificationError:
        return None


def two_stage_trial(
    setup: CampaignSetup, truth_mm_deg: Mapping[str, float], noise_amplitude: float,
    joint_noise_amplitude: float, noise_kind: str, seed: Sequence[int],
) -> dict[str, float] | None:
    """Stage 1, then stage 2 with stage 1's estimates held (the paper's procedure)."""
    truth_si = to_si(truth_mm_deg)
    rng = np.random.default_rng(list(seed))
    try:
        stage1 = _plane_estimates(setup, truth_si, NoiseModel(noise_amplitude, noise_kind), rng, None, "paper")
        stage2 = _edge_estimates(setup, truth_si, NoiseModel(joint_noise_amplitude, noise_kind), rng, to_si(stage1))
    except IdentificationError:
        return None
    return {**stage1, **stage2}


# ---- running tasks -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Task:
    point: int
    function: Callable
    args: tuple


def _run(tasks: Sequence[_Task], executor: Executor | None, workers: int | None,
         progress: Progress | None) -> list:
    own = executor is None
    if own:
        executor = ProcessPoolExecutor(max_workers=workers or os.cpu_count(),
                                       initializer=_die_with_parent, initargs=(os.getpid(),))
    results: list = [None] * len(tasks)
    try:
        futures = {executor.submit(task.function, *task.args): i for i, task in enumerate(tasks)}
        for done, future in enumerate(as_completed(futures), start=1):
            results[futures[future]] = future.result()
            if progress is not None:
                progress(done, len(tasks))
    except BaseException:
        if own:
            _stop_workers(executor)
        raise
    finally:
        if own:
            executor.shutdown(cancel_futures=True)
    return results


@contextlib.contextmanager
def worker_pool(workers: int | None = None) -> Iterator[Executor]:
    """A process pool of ``workers`` (default ``os.cpu_count()``) whose workers die with this
    process, for several studies in a row; stopped at once on an error or an interrupt."""
    executor = ProcessPoolExecutor(max_workers=workers or os.cpu_count(), initializer=_die_with_parent,
                                   initargs=(os.getpid(),))
    try:
        yield executor
    except BaseException:
        _stop_workers(executor)
        raise
    finally:
        executor.shutdown(cancel_futures=True)


def run_trials(function: Callable, arguments: Sequence[tuple], executor: Executor | None = None,
               workers: int | None = None, progress: Progress | None = None) -> list:
    """``function(*args)`` for every argument tuple, in order, on ``executor`` or on a process
    pool whose workers die with this process (stopped at once on an error or an interrupt)."""
    return _run([_Task(0, function, tuple(args)) for args in arguments], executor, workers, progress)


#: How long a scheduler given by address may take to answer, in [s].
SCHEDULER_TIMEOUT_S = 10.0


@contextlib.contextmanager
def dask_executor(scheduler: str | None = None, workers: int | None = None) -> Iterator[Executor]:
    """An executor on a ``dask.distributed`` cluster, for :func:`run_study`'s ``executor``.

    The cluster is the scheduler at ``scheduler`` (its workers need this package importable), or
    a ``LocalCluster`` of ``workers`` single-threaded worker processes on this machine, bound to
    127.0.0.1, no dashboard. Every worker imports the trial code before the executor is given
    (part of the start-up). Leaving the block closes the client and a cluster it started, with
    its processes, also on an error or Ctrl-C.

    Args:
        scheduler: Scheduler address (``tcp://host:8786``), or None for a local cluster.
        workers: Worker processes of the local cluster (default: ``os.cpu_count()``).

    Raises:
        IdentificationError: dask.distributed is not installed (the message gives the install
            command), or the scheduler does not answer within ``SCHEDULER_TIMEOUT_S``.
    """
    try:
        import logging

        from distributed import Client, LocalCluster
    except ImportError as err:
        raise IdentificationError(
            "dask.distributed is not installed: pip install 'delta-pin[distributed]'"
        ) from err
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            # dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, which switches off
            # glibc's adaptive mmap threshold: every array above 128 kB is then mapped and
            # unmapped afresh, and a trial runs about 20 % slower; glibc's default is kept
            import dask

            stack.enter_context(dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}))
            address = stack.enter_context(LocalCluster(
                n_workers=workers or os.cpu_count(), threads_per_worker=1, processes=True,
                host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR,
            ))
        else:
            address = scheduler
        try:
            client = stack.enter_context(Client(address, timeout=SCHEDULER_TIMEOUT_S))
        except (OSError, TimeoutError) as err:
            raise IdentificationError(f"cannot reach the dask scheduler at {scheduler}: {err}") from err
        # the workers are fresh processes: they load the trial code now, as part of the
        # cluster's start-up, rather than in their first trials
        client.run(importlib.import_module, __name__)
        # not pure: dask would merge two submissions of equal arguments into one
        yield client.get_executor(pure=False)


_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """Worker initializer: be killed with the parent, whatever ends it; leave Ctrl-C to it.

    Linux's ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` sends SIGKILL to the worker when the process
    that forked it dies, even by SIGKILL; a parent already gone ends the worker at once.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:
        os._exit(1)


def _stop_workers(executor: Executor) -> None:
    """Kill the processes of our own pool now, rather than wait for their running trials."""
    for process in list(getattr(executor, "_processes", {}).values()):
        with contextlib.suppress(Exception):
            process.kill()
    executor.shutdown(wait=False, cancel_futures=True)


def _statistics(estimates: Sequence[dict | None], keys: Sequence[str]) -> tuple[dict, dict, int]:
    good = [e for e in estimates if e is not None]
    mean = {k: float(np.mean([e[k] for e in good])) if good else math.nan for k in keys}
    std = {k: float(np.std([e[k] for e in good], ddof=1)) if len(good) > 1 else math.nan for k in keys}
    return mean, std, len(estimates) - len(good)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence]) -> None:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([f"{v:.9g}" if isinstance(v, float) else v for v in row])
    _write_text(path, out.getvalue())


# The outputs of the study being run: written together at its end (run_study), never some.
_OUTPUTS: contextvars.ContextVar[OutputSet] = contextvars.ContextVar("study_outputs")


def _write_text(path: Path, text: str) -> None:
    _OUTPUTS.get().add_text(path, text)


class _Collected:
    """Outputs kept in memory by file name, for a study run inside another (the paper page)."""

    def __init__(self) -> None:
        self.files: dict[str, bytes] = {}

    def add_text(self, path: Path, text: str) -> None:
        self.add_bytes(path, text.encode("utf-8"))

    def add_bytes(self, path: Path, data: bytes) -> None:
        self.files[Path(path).name] = bytes(data)


def collect_study(name: str, setup: CampaignSetup, trials: int, seed: int, executor: Executor | None,
                  workers: int | None, progress: Progress | None) -> dict[str, bytes]:
    """Run one study and return its files by name, in memory (nothing is written)."""
    collected = _Collected()
    token = _OUTPUTS.set(collected)
    try:
        STUDIES[name](setup, Path("."), int(trials), int(seed), executor, workers, progress)
    finally:
        _OUTPUTS.reset(token)
    return collected.files


def _figure(rows: int, cols: int, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
    figure.suptitle(title, fontsize=10)
    return figure, axes


def _save(figure, path: Path) -> None:
    import matplotlib.pyplot as plt

    figure.tight_layout()
    png = io.BytesIO()
    figure.savefig(png, dpi=110, format="png")
    plt.close(figure)
    _OUTPUTS.get().add_bytes(path, png.getvalue())


def _plane_truth(truth: Mapping[str, float]) -> dict[str, float]:
    return {k: truth.get(k, 0.0) for k in PLANE_KEYS}


# ---- sensor location (Fig. 5) ---------------------------------------------------------------

_SENSOR_ERRORS = (
    ("sensor_d_x_mm", (-5.0, -2.5, 0.0, 2.5, 5.0)),
    ("sensor_delta_x_deg", (-3.0, -1.5, 0.0, 1.5, 3.0)),
    ("sensor_d_z_mm", (-2.0, 0.0, 2.0)),
)
_THETA4_MODES = (("theta4", (0.0,)), ("theta4+pi", (0.0, math.pi)))


def _rotation(truth_si: Mapping[str, float]) -> np.ndarray:
    import pinocchio as pin

    return np.asarray(pin.rpy.rpyToMatrix(
        truth_si.get("delta_x_deg", 0.0), truth_si.get("delta_y_deg", 0.0), truth_si.get("delta_z_deg", 0.0)))


def predicted_d_z_shift(setup: CampaignSetup, truth_mm_deg: Mapping[str, float], error_key: str,
                        value: float, theta4: Sequence[float]) -> float:
    """First-principles shift of the identified d_z (mm) caused by one sensor error.

    The plate keeps the base's orientation ``R``, so the ray and the sensor's lever arm are the
    same at every knot: a sensor translation ``e`` moves every ray origin by ``R Rz(theta4) e``
    and every reading by the same amount, which only ``d_z`` can absorb,
    ``Delta d_z = mean over theta4 of (R Rz(theta4) e)_z``. A sensor rotation turns the ray
    ``u -> u'``; the reading ``(h - o_z) / u_z'`` equals the model's ``(h - o_z - Delta) / u_z``
    when ``Delta = (h - o_z) (1 - u_z / u_z')``, averaged over theta4 and taken at the mean
    stand-off. Other errors: 0 (to first order).
    """
    truth_si = to_si(truth_mm_deg)
    rotation = _rotation({**truth_si, "delta_z_deg": 0.0})
    shifts = []
    standoff = setup.grid.height + setup.sensor_offset[2] - setup.plane_height
    u = -rotation[:, 2]
    for angle in theta4:
        spin = np.array([[math.cos(angle), -math.sin(angle), 0.0], [math.sin(angle), math.cos(angle), 0.0], [0, 0, 1.0]])
        if error_key.startswith("sensor_d_"):
            e = np.zeros(3)
            e["xyz".index(error_key[-4])] = value * 1e-3
            shifts.append((rotation @ spin @ e)[2])
        else:
            axis = "xyz".index(error_key[-5])
            tilted = _rotation({f"delta_{'xyz'[axis]}_deg": math.radians(value)})
            u_prime = -(rotation @ spin @ tilted)[:, 2]
            height_gap = standoff * u[2]
            shifts.append(height_gap * (1.0 - u[2] / u_prime[2]))
    return float(np.mean(shifts)) * 1e3


def _sensor_location(setup, out_dir, trials, seed, executor, workers, progress):
    truth = _plane_truth(PAPER_TRUTH_MM_DEG)
    points, tasks = [], []
    for error_key, values in _SENSOR_ERRORS:
        for mode, theta4 in _THETA4_MODES:
            design = with_grid(setup, theta4=theta4)
            for value in values:
                p = len(points)
                points.append((error_key, value, mode, design, theta4))
                case = {**truth, error_key: value}
                # One sample per visit: the sample std is 0 and the visits get equal weights;
                # with 30 identical samples the round-off std (1e-18) would skew the paper's 1/s.
                tasks.append(_Task(p, plane_trial, (with_grid(design, samples=1), case, 0.0, "uniform", (seed, p, 0))))
                tasks += [
                    _Task(p, plane_trial, (design, case, PAPER_NOISE.amplitude, PAPER_NOISE.kind, (seed, p, t + 1)))
                    for t in range(trials)
                ]
    results = _run(tasks, executor, workers, progress)
    by_point: dict[int, list] = {}
    exact: dict[int, dict] = {}
    for task, result in zip(tasks, results):
        if task.args[2] == 0.0:
            exact[task.point] = result
        else:
            by_point.setdefault(task.point, []).append(result)
    bounds = {mode: plane_stage_bound(with_grid(setup, theta4=theta4), to_si(truth), PAPER_NOISE)
              for mode, theta4 in _THETA4_MODES}
    rows, table = [], {}
    for p, (error_key, value, mode, design, theta4) in enumerate(points):
        mean, std, failed = _statistics(by_point.get(p, []), PLANE_KEYS)
        predicted = predicted_d_z_shift(design, truth, error_key, value, theta4)
        for key in PLANE_KEYS:
            noise_free = exact[p][key] - truth[key] if exact.get(p) else math.nan
            expected = predicted if key == "d_z_mm" else 0.0
            rows.append([error_key, value, mode, key, truth[key], mean[key], std[key], bounds[mode].std[key],
                         noise_free, expected, len(by_point.get(p, [])) - failed, failed])
            table[(error_key, value, mode, key)] = (mean[key] - truth[key], std[key], bounds[mode].std[key],
                                                   noise_free, expected)
    csv_path = out_dir / "sensor-location.csv"
    _write_csv(csv_path, ["error_key", "error_value", "theta4_mode", "parameter", "truth", "mean", "std",
                          "crb_std", "noise_free_shift", "predicted_shift", "trials", "failed"], rows)
    summary = _sensor_summary(table, setup, truth)
    _write_text(out_dir / "summary.txt", summary)
    figure, axes = _figure(3, 3, "Sensor mounting errors vs stage-1 estimates (paper Fig. 5), "
                                 "noise +-0.1 mm; band: CRB +-1 sigma around the noise-free shift")
    for row, (error_key, values) in enumerate(_SENSOR_ERRORS):
        for col, key in enumerate(("delta_x_deg", "theta1_off_deg", "d_z_mm")):
            ax = axes[row][col]
            for mode, colour in zip(("theta4", "theta4+pi"), ("tab:red", "tab:blue")):
                shift = np.array([table[(error_key, v, mode, key)][0] for v in values])
                spread = np.array([table[(error_key, v, mode, key)][1] for v in values])
                bound = np.array([table[(error_key, v, mode, key)][2] for v in values])
                exact_shift = np.array([table[(error_key, v, mode, key)][3] for v in values])
                ax.errorbar(values, shift, yerr=spread, fmt="o", color=colour, capsize=3, label=f"{mode}: MC mean +- std")
                ax.fill_between(values, exact_shift - bound, exact_shift + bound, color=colour, alpha=0.15)
                if key == "d_z_mm":
                    predicted = [table[(error_key, v, mode, key)][4] for v in values]
                    ax.plot(values, predicted, "--", color=colour, label=f"{mode}: predicted")
            ax.set_xlabel(error_key)
            ax.set_ylabel(f"identified - true {key}")
            ax.grid(alpha=0.3)
            if row == 0 and col == 2:
                ax.legend(fontsize=6)
    _save(figure, out_dir / "sensor-location.png")
    return csv_path


def _sensor_summary(table, setup, truth) -> str:
    lines = ["Sensor-location study (the paper's section 6a, Fig. 5): shifts of the stage-1 estimates, "
             "noise-free fits (exact) and first-principles predictions.", ""]

    def worst(error_key, mode, keys):
        return max(abs(table[(error_key, v, mode, k)][3]) for (e, v, m, k) in table
                   if e == error_key and m == mode and k in keys)

    others = tuple(k for k in PLANE_KEYS if k != "d_z_mm")
    for error_key, unit in (("sensor_d_x_mm", "mm"), ("sensor_delta_x_deg", "deg")):
        lines.append(
            f"{error_key}: theta4 and theta4+pi: largest shift of delta_x, delta_y, offsets "
            f"{worst(error_key, 'theta4+pi', others):.2e}, of d_z {worst(error_key, 'theta4+pi', ('d_z_mm',)):.2e} mm; "
            f"theta4 alone: delta_x, delta_y, offsets {worst(error_key, 'theta4', others):.2e}, "
            f"d_z {worst(error_key, 'theta4', ('d_z_mm',)):.2e} mm"
        )
    for error_key in ("sensor_d_x_mm", "sensor_delta_x_deg", "sensor_d_z_mm"):
        for mode in ("theta4", "theta4+pi"):
            cells = sorted((v, table[(e, v, m, "d_z_mm")]) for (e, v, m, k) in table
                           if e == error_key and m == mode and k == "d_z_mm")
            text = ", ".join(f"{v:+g}: {c[3]:+.4f} (predicted {c[4]:+.4f})" for v, c in cells)
            lines.append(f"d_z shift [mm] for {error_key} with {mode}: {text}")
    dy = truth["delta_y_deg"]
    lines += [
        "",
        "Findings:",
        "- With theta4 and theta4+pi, the six stage-1 parameters do not move with d_xc and delta_xc to "
        "first order: the lever arm R Rz(theta4) e and the ray tilt change sign between the two visits "
        "and cancel in the combined reading. What is left of delta_xc is of second order "
        "(1 - cos delta_xc: the ray is longer by t (1/cos - 1), ~0.05 mm at 3 deg) and goes into d_z.",
        f"- With theta4 alone, d_z takes up the lateral error times the tilt: the lever arm rises by "
        f"(R e_x)_z d_xc = -sin(delta_y) d_xc, {-math.sin(math.radians(dy)):+.5f} d_xc here (delta_y = {dy:g} deg), "
        "the same at every knot because the plate keeps the base's orientation; the noise-free fits match "
        "the prediction. delta_x, delta_y and the offsets still do not move: a constant shift of every "
        "reading is exactly a change of d_z.",
        "- d_zc goes into d_z entirely (Delta d_z = cos(delta_x) cos(delta_y) d_zc), with one theta4 or two: "
        "no choice of theta4 separates them, since both move the ray origin along the plate's z.",
        "- Against the paper (Fig. 5 is not available as data, only its text: 'robust for delta_x, delta_y, "
        "theta_off with two measurements; d_z not compensated'): the exact model agrees that the tilts and "
        "offsets are robust with two measurements, and finds them robust with one measurement as well "
        "(the paper implies they are not). 'd_z not compensated' holds for d_zc (fully, any theta4) and for "
        "the second-order part of delta_xc, and for d_xc only with theta4 alone; with two measurements "
        "d_xc leaves d_z unchanged. The paper's first-order model of the plate and sensor may carry "
        "terms the exact model does not, and its figure may show noise-level wander rather than bias.",
        "- The paper's weights w ~ 1/s use each visit's *sample* std, which scatters (~13 % for 30 "
        "samples): the two visits of a knot are not weighted equally and the cancellation of d_xc is "
        "only as good as the weights are equal. The lever-arm difference between the visits, "
        "2 sin(tilt) d_xc, then adds noise to every knot: Monte Carlo std over CRB, worst stage-1 "
        f"parameter, with theta4+pi: {_inflation(table, 'sensor_d_x_mm', 0.0):.2f} at d_xc = 0 and "
        f"{_inflation(table, 'sensor_d_x_mm', 5.0):.2f} at d_xc = 5 mm (inverse-variance weights "
        "scatter twice as much; equal weights, combine='separate' or the known noise std, keep the "
        "cancellation).",
        "- Monte Carlo spreads in sensor-location.csv agree with the Cramer-Rao bound of each design "
        "(column crb_std); theta4 alone halves the readings per knot, hence sqrt(2) larger bounds.",
    ]
    return "\n".join(lines) + "\n"


def _inflation(table, error_key: str, value: float) -> float:
    ratios = [table[(error_key, value, "theta4+pi", k)][1] / table[(error_key, value, "theta4+pi", k)][2]
              for k in PLANE_KEYS]
    return float(max(ratios))


# ---- grid size ------------------------------------------------------------------------------


#: Knots per side of the grid-size study: M = 9 ... 256.
_GRID_SIDES = tuple(range(3, 17))


def _grid_size(setup, out_dir, trials, seed, executor, workers, progress):
    truth = _plane_truth(PAPER_TRUTH_MM_DEG)
    sizes = _GRID_SIDES
    tasks = []
    for p, n in enumerate(sizes):
        design = with_grid(setup, knots=(n, n))
        tasks += [_Task(p, plane_trial, (design, truth, PAPER_NOISE.amplitude, PAPER_NOISE.kind, (seed, p, t)))
                  for t in range(trials)]
    results = _run(tasks, executor, workers, progress)
    rows, stats = [], {}
    for p, n in enumerate(sizes):
        mean, std, failed = _statistics([r for t, r in zip(tasks, results) if t.point == p], PLANE_KEYS)
        bound = plane_stage_bound(with_grid(setup, knots=(n, n)), to_si(truth), PAPER_NOISE)
        for key in PLANE_KEYS:
            rows.append([n, n * n, key, truth[key], mean[key], std[key], bound.std[key],
                         std[key] / bound.std[key], bound.condition_number, trials - failed, failed])
            stats[(n, key)] = (std[key], bound.std[key])
    csv_path = out_dir / "grid-size.csv"
    _write_csv(csv_path, ["knots_per_side", "M", "parameter", "truth", "mean", "std", "crb_std",
                          "std_over_crb", "condition_number", "trials", "failed"], rows)
    figure, axes = _figure(2, 3, f"Number of knots M (grid {setup.grid.size[0] * 1e3:g} mm square), "
                                 f"noise +-0.1 mm, {trials} trials: MC std (dots) and CRB (line)")
    m = [n * n for n in sizes]
    for ax, key in zip(axes.flat, PLANE_KEYS):
        ax.plot(m, [stats[(n, key)][0] for n in sizes], "o", label="Monte Carlo std")
        ax.plot(m, [stats[(n, key)][1] for n in sizes], "-", label="Cramer-Rao bound")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("M")
        ax.set_ylabel(f"std {key}")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=7)
    _save(figure, out_dir / "grid-size.png")
    _write_text(out_dir / "summary.txt", _grid_summary(stats, sizes, trials))
    return csv_path


def _ratio_line(pairs: Sequence[tuple[float, float]], trials: int) -> str:
    """Monte Carlo std over bound across a study's rows, with the Monte Carlo error of one ratio."""
    ratios = [a / b for a, b in pairs if b > 0 and math.isfinite(a)]
    return (f"Monte Carlo std / Cramer-Rao bound over {len(ratios)} rows: {min(ratios):.2f} to {max(ratios):.2f}, "
            f"mean {float(np.mean(ratios)):.2f} ({trials} trials: Monte Carlo error of one ratio "
            f"{1 / math.sqrt(2 * (trials - 1)):.2f})")


def _grid_summary(stats, sizes, trials: int) -> str:
    m = [n * n for n in sizes]
    lines = ["Grid-size study (the paper's section 6b: 'not really sensitive to the number of measurements', "
             "64 and 100 knots 'more accurate'), noise +-0.1 mm per reading.", "",
             _ratio_line(list(stats.values()), trials), ""]
    for key in PLANE_KEYS:
        bound = [stats[(n, key)][1] for n in sizes]
        slope = float(np.polyfit(np.log(m), np.log(bound), 1)[0])
        lines.append(f"{key}: std {stats[(sizes[0], key)][0]:.3f} at M = {m[0]} to {stats[(sizes[-1], key)][0]:.3f} "
                     f"at M = {m[-1]}; bound slope {slope:+.2f} in log-log (-0.5 would be 1/sqrt(M))")
    lines += ["", "Finding: the spread falls steadily with M (a tilt's information is sum x^2 = M L^2 (n + 1) / "
              "(3 (n - 1)) on n x n knots over +-L: about M^-0.4), with no optimum at 64 or 100 knots: the paper's "
              "insensitivity is not reproduced (study noise-readings tries both readings of its noise)."]
    return "\n".join(lines) + "\n"


# ---- noise (Fig. 6) -------------------------------------------------------------------------

_PLANE_NOISE_MM = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
_JOINT_NOISE_DEG = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)


def _noise(setup, out_dir, trials, seed, executor, workers, progress):
    truth = dict(PAPER_TRUTH_MM_DEG)
    tasks = []
    for p, a in enumerate(_PLANE_NOISE_MM):
        tasks += [_Task(p, plane_trial, (setup, truth, a * 1e-3, "uniform", (seed, p, t))) for t in range(trials)]
    offset = len(_PLANE_NOISE_MM)
    for q, a in enumerate(_JOINT_NOISE_DEG):
        p = offset + q
        tasks += [_Task(p, edge_trial, (setup, truth, math.radians(a), "uniform", (seed, p, t))) for t in range(trials)]
    results = _run(tasks, executor, workers, progress)
    rows, stats = [], {}
    plane_unit = plane_stage_bound(setup, to_si(truth), NoiseModel(1e-3, "uniform"))
    edge_unit = edge_stage_bound(setup, to_si(truth), NoiseModel(math.radians(1.0), "uniform"))
    for p in range(offset + len(_JOINT_NOISE_DEG)):
        stage = "plane" if p < offset else "edges"
        a = _PLANE_NOISE_MM[p] if stage == "plane" else _JOINT_NOISE_DEG[p - offset]
        keys, unit = (PLANE_KEYS, plane_unit) if stage == "plane" else (EDGE_KEYS, edge_unit)
        mean, std, failed = _statistics([r for t, r in zip(tasks, results) if t.point == p], keys)
        for key in keys:
            bound = unit.std[key] * a
            rows.append([stage, a, "mm" if stage == "plane" else "deg", key, truth[key], mean[key], std[key],
                         bound, trials - failed, failed])
            stats[(stage, a, key)] = (mean[key] - truth[key], std[key], bound)
    csv_path = out_dir / "noise.csv"
    _write_csv(csv_path, ["stage", "noise_amplitude", "noise_unit", "parameter", "truth", "mean", "std",
                          "crb_std", "trials", "failed"], rows)
    figure, axes = _figure(2, 3, f"Noise sensitivity (paper Fig. 6), uniform +-a, {trials} trials: "
                                 "MC mean error +- std, CRB +-1 sigma band")
    plots = [("plane", k, _PLANE_NOISE_MM, "reading noise a [mm]") for k in ("delta_x_deg", "d_z_mm", "theta1_off_deg")]
    plots += [("edges", k, _JOINT_NOISE_DEG, "joint noise a [deg]") for k in ("d_x_mm", "d_y_mm", "delta_z_deg")]
    for ax, (stage, key, levels, label) in zip(axes.flat, plots):
        err = np.array([stats[(stage, a, key)][0] for a in levels])
        spread = np.array([stats[(stage, a, key)][1] for a in levels])
        bound = np.array([stats[(stage, a, key)][2] for a in levels])
        ax.errorbar(levels, err, yerr=spread, fmt="o", capsize=3, label="MC mean +- std")
        ax.fill_between(levels, -bound, bound, alpha=0.2, label="CRB +-1 sigma")
        ax.set_xlabel(label)
        ax.set_ylabel(f"identified - true {key}")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    _save(figure, out_dir / "noise.png")
    _write_text(out_dir / "summary.txt", _noise_summary(stats, trials))
    return csv_path


def _noise_summary(stats, trials: int) -> str:
    pairs = [(v[1], v[2]) for v in stats.values()]
    lines = ["Noise study (the paper's Fig. 6 and section 6c: 'random errors should be less than 0.3 mm to have "
             "the parameters accuracy about +-0.1 mm ... and +-0.1 deg'; section 6d: robust below +-0.25 deg on "
             "the joints).", "", _ratio_line(pairs, trials), ""]
    for key in ("delta_x_deg", "d_z_mm", "theta1_off_deg"):
        lines.append(f"stage 1 at +-0.3 mm per reading: {key} std {stats[('plane', 0.3, key)][1]:.3f} "
                     f"(bound {stats[('plane', 0.3, key)][2]:.3f})")
    for key in EDGE_KEYS:
        lines.append(f"stage 2 at +-0.2 deg per joint: {key} std {stats[('edges', 0.2, key)][1]:.3f} "
                     f"(bound {stats[('edges', 0.2, key)][2]:.3f})")
    return "\n".join(lines) + "\n"


# ---- tables 1 and 2 -------------------------------------------------------------------------


def _tables(setup, out_dir, trials, seed, executor, workers, progress):
    tasks, cases = [], []
    for row, (m, nominal, identified) in enumerate(PAPER_TABLE_1):
        n = int(round(math.sqrt(m)))
        design = with_grid(setup, knots=(n, n))
        truth = {**_plane_truth({}), **dict(zip(TABLE_1_KEYS, map(float, nominal)))}
        p = len(cases)
        cases.append(("1", row + 1, m, design, truth, dict(zip(TABLE_1_KEYS, identified)), TABLE_1_KEYS))
        tasks += [_Task(p, plane_trial, (design, truth, PAPER_NOISE.amplitude, PAPER_NOISE.kind, (seed, p, t)))
                  for t in range(trials)]
    for row, (nominal, identified) in enumerate(PAPER_TABLE_2):
        truth = {**_plane_truth({}), **dict(zip(EDGE_KEYS, map(float, nominal)))}
        p = len(cases)
        m = setup.grid.knots[0] * setup.grid.knots[1]
        cases.append(("2", row + 1, m, setup, truth, dict(zip(EDGE_KEYS, identified)), EDGE_KEYS))
        tasks += [_Task(p, two_stage_trial, (setup, truth, PAPER_NOISE.amplitude, TABLE_JOINT_NOISE.amplitude,
                                             "uniform", (seed, p, t))) for t in range(trials)]
    results = _run(tasks, executor, workers, progress)
    rows, text = [], []
    header = f"{'table':>5} {'row':>3} {'M':>4} {'parameter':<15} {'nominal':>8} {'paper':>8} " \
             f"{'mean':>9} {'std':>8} {'CRB':>8} {'paper-nom':>9}"
    text.append("Paper tables 1 and 2 replayed: nominal errors as truth, simulated identification "
                f"(plane noise +-0.1 mm, joint noise +-0.1 deg, {trials} trials).")
    text.append(header)
    for p, (table, row, m, design, truth, paper, keys) in enumerate(cases):
        mean, std, failed = _statistics([r for t, r in zip(tasks, results) if t.point == p], keys)
        if table == "1":
            bound = plane_stage_bound(design, to_si(truth), PAPER_NOISE)
        else:
            bound = edge_stage_bound(design, to_si(truth), TABLE_JOINT_NOISE)
        for key in keys:
            rows.append([table, row, m, key, truth[key], paper[key], mean[key], std[key], bound.std[key],
                         paper[key] - truth[key], trials - failed, failed])
            text.append(f"{table:>5} {row:>3} {m:>4} {key:<15} {truth[key]:>8.2f} {paper[key]:>8.2f} "
                        f"{mean[key]:>9.3f} {std[key]:>8.3f} {bound.std[key]:>8.3f} {paper[key] - truth[key]:>+9.2f}")
    text.append("Table 1 row 1: the paper's identified delta_yP is +1.11 for a nominal -1 (sign misprint "
                "or convention); the simulation identifies the nominal sign. The paper's experimental "
                "errors (up to 0.3 deg on the offsets) are two to three times the bound (~0.1 deg at "
                "+-0.1 mm): its experiment had errors or noise the simulation does not hold.")
    csv_path = out_dir / "tables.csv"
    _write_csv(csv_path, ["table", "row", "M", "parameter", "nominal", "paper_identified", "mean", "std",
                          "crb_std", "paper_error", "trials", "failed"], rows)
    _write_text(out_dir / "tables.txt", "\n".join(text) + "\n")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(13.0, 5.0), squeeze=False, gridspec_kw={"width_ratios": [1.6, 1.0]})
    figure.suptitle("Paper tables 1-2: identification error, paper experiment vs simulation (mean +- std) and CRB",
                    fontsize=11)
    for ax, table in zip(axes[0], ("1", "2")):
        selected = [r for r in rows if r[0] == table]
        x = np.arange(len(selected))
        paper_error = np.array([r[9] for r in selected])
        simulated = np.array([r[6] - r[4] for r in selected])
        spread = np.array([r[7] for r in selected])
        ax.plot(x, paper_error, "s", color="tab:red", label="paper identified - nominal")
        ax.errorbar(x, simulated, yerr=spread, fmt="o", capsize=2, label="simulation mean - truth +- std")
        ax.fill_between(x, [-r[8] for r in selected], [r[8] for r in selected], alpha=0.2, label="CRB +-1 sigma")
        # One outlier (table 1 row 1's delta_yP, a sign misprint) would squash every other point:
        # the axis holds the rest and an arrow names what is off the scale.
        body = np.abs(np.concatenate([np.delete(paper_error, np.argmax(np.abs(paper_error))), simulated + spread,
                                      simulated - spread]))
        limit = 1.25 * float(np.max(body))
        ax.set_ylim(-limit, limit)
        for i in np.flatnonzero(np.abs(paper_error) > limit):
            r = selected[i]
            ax.annotate(f"row {r[1]} {r[3]}: {paper_error[i]:+.2f}\n(off scale)", xy=(i, np.sign(paper_error[i]) * limit),
                        xytext=(i + 2, np.sign(paper_error[i]) * 0.7 * limit), fontsize=9,
                        arrowprops={"arrowstyle": "->", "color": "tab:red"})
        rows_of = [r[1] for r in selected]
        starts = [i for i in range(len(selected)) if i == 0 or rows_of[i] != rows_of[i - 1]]
        for i in starts[1:]:
            ax.axvline(i - 0.5, color="0.8", linewidth=0.8)
        centres = [(a + b - 1) / 2 for a, b in zip(starts, [*starts[1:], len(selected)])]
        ax.set_xticks(centres)
        ax.set_xticklabels([f"row {rows_of[i]}" for i in starts], fontsize=9)
        keys = list(dict.fromkeys(r[3] for r in selected))
        ax.set_xlabel("each row: " + ", ".join(keys), fontsize=9)
        ax.set_title(f"table {table}", fontsize=10)
        ax.set_ylabel("error (deg or mm)")
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].legend(fontsize=8, loc="lower left")
    _save(figure, out_dir / "tables.png")
    return csv_path


def _edge_sensor_location(*args):
    from identification.delta4.studies.edge_sensor_location import run_edge_sensor_location

    return run_edge_sensor_location(*args)


def _reference_campaign(*args):
    from identification.delta4.studies.reference_campaign_study import run_reference_campaign

    return run_reference_campaign(*args)


def _noise_readings(*args):
    from identification.delta4.studies.noise_readings import run_noise_readings

    return run_noise_readings(*args)


def _table_causes(*args):
    from identification.delta4.studies.table_analysis import run_table_causes

    return run_table_causes(*args)


def _first_order(setup, out_dir, trials, seed, executor, workers, progress):
    from identification.delta4.studies.first_order_study import first_order_outputs

    return first_order_outputs(setup, out_dir, trials, seed, executor, workers, progress)


def _sensor(setup, out_dir, trials, seed, executor, workers, progress):
    from identification.delta4.studies.sensor_studies import sensor_study_outputs

    return sensor_study_outputs(setup, out_dir, trials, seed, executor, workers, progress)


def _paper(setup, out_dir, trials, seed, executor, workers, progress):
    from identification.delta4.studies.paper_page import paper_outputs

    return paper_outputs(setup, out_dir, trials, seed, executor, workers, progress)


#: Each study: its function, and the paper's figure or section it answers.
STUDIES = {
    "edge-sensor-location": _edge_sensor_location,
    "first-order": _first_order,
    "grid-size": _grid_size,
    "noise": _noise,
    "noise-readings": _noise_readings,
    "paper": _paper,
    "reference-campaign": _reference_campaign,
    "sensor": _sensor,
    "sensor-location": _sensor_location,
    "table-causes": _table_causes,
    "tables": _tables,
}
#: The paper's figure or section each study answers (named in its summary).
PAPER_ITEMS = {
    "edge-sensor-location": "section 6d (stage 2's sensor location)",
    "first-order": "sections 4.1 and 6 (the first-order model d_i = Z - h_P, 'validate modeling approximations')",
    "grid-size": "section 6b (number of measurements M)",
    "noise": "Fig. 6 and section 6c (measurement noise), section 6d (joint noise at the edges)",
    "noise-readings": "section 6b and Fig. 6 under both readings of the noise",
    "paper": "the whole paper, figure by figure (paper.md)",
    "reference-campaign": "section 7c (the reference campaign)",
    "sensor": "sections 6c and 7a (the surface state, the LB-12 sensor)",
    "sensor-location": "Fig. 5 and section 6a (sensor location), section 5 (theta4 and theta4 + pi)",
    "table-causes": "Tables 1 and 2 (their noise, Table 1's theta3 bias)",
    "tables": "Tables 1 and 2 (experimental results)",
}


def run_study(
    name: str,
    setup: CampaignSetup,
    out_dir: str | PathLike[str],
    *,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    executor: Executor | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
) -> Path:
    """Run one study by Monte Carlo and write its CSV and PNG (and text summaries) into a folder.

    Args:
        name: A key of :data:`STUDIES` (its paper item: :data:`PAPER_ITEMS`).
        setup: The campaign (plane, cylinders, grid and sweep plans).
        out_dir: Output folder, created if needed. Every file of the study is written at the
            end, all together (:class:`~identification.outputs.atomic_output.OutputSet`): a failed or
            interrupted study writes nothing.
        trials: Monte Carlo trials per point of the study.
        seed: Base seed; trial ``t`` of point ``p`` uses ``(seed, p, t)``.
        executor: A :class:`concurrent.futures.Executor` to run the trials on (a dask
            ``Client.get_executor()`` works); default: a process pool of ``workers``.
        workers: Processes of the default pool (default: ``os.cpu_count()``).
        progress: Called with ``(done, total)`` trials after each one finishes.

    Returns:
        The CSV written.

    Raises:
        IdentificationError: An unknown study name, fewer than 2 trials, or a setup without
            the plans the study needs.
    """
    if name not in STUDIES:
        raise IdentificationError(f"unknown study {name!r}; valid: {', '.join(sorted(STUDIES))}")
    if trials < 2:
        raise IdentificationError(f"a study needs at least 2 trials for a spread, got {trials}")
    if setup.grid is None or setup.sweep is None or not setup.cylinders:
        raise IdentificationError(f"{setup.source}: a study needs [grid], [sweep] and cylinders")
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise IdentificationError(f"{folder} is a file, not a folder")
    outputs = OutputSet()
    token = _OUTPUTS.set(outputs)
    try:
        path = STUDIES[name](setup, folder, int(trials), int(seed), executor, workers, progress)
    finally:
        _OUTPUTS.reset(token)
    with made_folder(folder):       # a study that cannot be written leaves no folder it made
        outputs.commit()
    return path
