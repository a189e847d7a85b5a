"""Faults a hostile user finds (issue 15): nothing lost, nothing left running, no confident wrong answer.

Each test reproduces one defect of the issue and checks its fix against something independent
of the code under test: the bytes the files held before, the process table in ``/proc``, the
kernel's list of listening sockets, the chi-square law, and a Monte Carlo of the estimates.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import require
from identification.cli import main
from identification.delta4.setup import paper_setup, write_setup
from identification.errors import IdentificationError, SolverError
from identification.outputs import atomic_output as atomic_output
from identification.outputs.atomic_output import TEMPORARY_SUFFIX, OutputSet
from identification.outputs.text_files import write_json

ROOT = Path(__file__).resolve().parent.parent
TRUTH = {
    "delta_x_deg": 0.9, "delta_y_deg": -1.3, "d_z_mm": 1.2,
    "theta1_off_deg": -0.8, "theta2_off_deg": 1.1, "theta3_off_deg": 0.6,
    "d_x_mm": 2.0, "d_y_mm": -3.0, "delta_z_deg": 0.7,
    "sensor_d_x_mm": 0.5, "sensor_d_y_mm": -0.3,
}
NOISE_MM = 0.1          # uniform half-width; the set-up states its std
EDGE_NOISE_DEG = 0.05


def _small_setup(knots=(4, 4), samples=5):
    setup = paper_setup()
    return dataclasses.replace(setup, grid=dataclasses.replace(setup.grid, knots=knots, samples=samples))


def _inputs(folder: Path, setup=None, truth=None) -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    write_setup(setup or _small_setup(), folder / "input.toml")
    write_json(truth or TRUTH, folder / "input_truth.json")
    return folder / "input.toml", folder / "input_truth.json"


def _simulate_args(setup: Path, truth: Path, out: Path, *extra: str) -> list[str]:
    return ["simulate", "--setup", str(setup), "--truth", str(truth), "--out", str(out),
            "--noise-mm", str(NOISE_MM), "--edge-noise-deg", str(EDGE_NOISE_DEG), *extra]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    """A small noisy campaign, its set-up stating the simulated noise."""
    folder = tmp_path_factory.mktemp("campaign")
    setup, truth = _inputs(folder)
    assert main(_simulate_args(setup, truth, folder)) == 0
    return folder


def _identify(folder: Path, *extra: str, setup: Path | None = None, plane=True, edges=True) -> list[str]:
    args = ["identify", "--setup", str(setup or folder / "setup.toml"), "--quiet"]
    if plane:
        args += ["--plane", str(folder / "plane.csv")]
    if edges:
        args += ["--edges", str(folder / "edges.csv")]
    return [*args, *extra]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _temporaries(folder: Path) -> list[str]:
    """Temporary files or folders left in ``folder`` or beside it."""
    places = [folder.parent] + ([folder] if folder.is_dir() else [])
    return sorted(p.name for place in places for p in place.iterdir() if TEMPORARY_SUFFIX in p.name)


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ---- a failed command writes nothing --------------------------------------------------------


def test_failed_urdf_leaves_the_json_byte_identical(campaign, tmp_path, capsys):
    result = tmp_path / "R.json"
    result.write_bytes(b'{"old": true}\n')
    status = main(_identify(campaign, "--json", str(result), "--urdf", "/nonexistent/x.urdf"))
    assert status == 2
    line = _one_line(capsys.readouterr().err)
    assert "/nonexistent/x.urdf" in line
    assert result.read_bytes() == b'{"old": true}\n'
    assert _temporaries(tmp_path) == []


def _count_writes(monkeypatch, run) -> int:
    calls = []
    real = atomic_output._write_all

    def counting(fd, data):
        calls.append(len(data))
        real(fd, data)

    monkeypatch.setattr(atomic_output, "_write_all", counting)
    assert run() == 0
    monkeypatch.setattr(atomic_output, "_write_all", real)
    return len(calls)


@pytest.mark.parametrize("command", ["simulate", "identify"])
def test_a_full_disk_at_any_write_leaves_every_file_as_it_was(campaign, tmp_path, monkeypatch, capsys, command):
    folder = tmp_path / "campaign"
    folder.mkdir()
    for name in ("setup.toml", "truth.json", "plane.csv", "edges.csv"):
        (folder / name).write_bytes((campaign / name).read_bytes())
    (folder / "result.json").write_bytes(b"old result\n")
    (folder / "calibrated.urdf").write_bytes(b"old urdf\n")
    setup, truth = _inputs(tmp_path / "inputs")
    if command == "simulate":
        def run():
            return main(_simulate_args(setup, truth, folder, "--force", "--seed", "7"))
    else:
        def run():
            return main(_identify(folder, "--json", str(folder / "result.json"),
                                  "--urdf", str(folder / "calibrated.urdf")))
    before = _snapshot(folder)
    writes = _count_writes(monkeypatch, run)
    after = _snapshot(folder)
    assert after != before and writes >= 2
    for name, data in before.items():       # put the old campaign back
        (folder / name).write_bytes(data)
    for name in set(after) - set(before):
        (folder / name).unlink()
    real = atomic_output._write_all
    for failing in range(1, writes + 1):
        count = [0]

        def full_disk(fd, data, failing=failing):
            count[0] += 1
            if count[0] == failing:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            real(fd, data)

        monkeypatch.setattr(atomic_output, "_write_all", full_disk)
        capsys.readouterr()
        assert run() == 2, failing
        assert "No space left on device" in _one_line(capsys.readouterr().err)
        assert _snapshot(folder) == before, failing
        assert _temporaries(folder) == [], failing


def test_a_rename_that_fails_puts_back_the_files_already_replaced(tmp_path, monkeypatch):
    first, second = tmp_path / "a.txt", tmp_path / "b.txt"
    first.write_text("old a")
    second.write_text("old b")
    real = os.replace
    seen = []

    def failing_replace(src, dst):
        seen.append(dst)
        if len(seen) == 2:
            raise OSError(errno.EIO, "injected")
        real(src, dst)

    monkeypatch.setattr(atomic_output.os, "replace", failing_replace)
    with pytest.raises(IdentificationError, match="injected"):
        with OutputSet() as out:
            out.add_text(first, "new a")
            out.add_text(second, "new b")
    assert first.read_text() == "old a" and second.read_text() == "old b"
    assert [p.name for p in tmp_path.iterdir() if TEMPORARY_SUFFIX in p.name] == []


# ---- simulate never mixes campaigns ---------------------------------------------------------


def test_simulate_refuses_a_campaign_folder_and_force_replaces_it_whole(campaign, tmp_path, capsys):
    folder = tmp_path / "campaign"
    folder.mkdir()
    for name in ("setup.toml", "truth.json", "plane.csv", "edges.csv"):
        (folder / name).write_bytes((campaign / name).read_bytes())
    (folder / "result.json").write_text("{}\n")
    (folder / "notes.txt").write_text("mine\n")
    before = _snapshot(folder)
    no_sweep = dataclasses.replace(_small_setup(), sweep=None)
    setup, truth = _inputs(tmp_path / "inputs", no_sweep)
    capsys.readouterr()
    assert main(_simulate_args(setup, truth, folder)) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(folder) in line and "--force" in line
    assert _snapshot(folder) == before
    assert main(_simulate_args(setup, truth, folder, "--force", "--seed", "9")) == 0
    names = set(_snapshot(folder))
    # the old edges.csv and result.json do not stay beside the new plane.csv; notes.txt stays
    assert names == {"setup.toml", "truth.json", "plane.csv", "notes.txt"}
    assert (folder / "notes.txt").read_text() == "mine\n"
    assert (folder / "plane.csv").read_bytes() != before["plane.csv"]
    assert _temporaries(folder) == []


# ---- signals at random points: old files or new ones, nothing left ---------------------------


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "identification.cli", *args]


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid``, from /proc (independent of the code under test)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = [], [pid]
    while frontier:
        current = frontier.pop()
        kids = [p for p, pp in parents.items() if pp == current]
        found += kids
        frontier += kids
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_gone(pids: list[int], timeout: float = 15.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _interrupted(args: list[str], delay: float, signum: int) -> tuple[int, list[int]]:
    proc = subprocess.Popen(_cli(*args), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + delay
    children: set[int] = set()
    while time.monotonic() < deadline and proc.poll() is None:
        children.update(_children(proc.pid))
        time.sleep(0.05)
    children.update(_children(proc.pid))
    if proc.poll() is None:
        proc.send_signal(signum)
    return proc.wait(timeout=60), sorted(children)


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_simulate_killed_at_random_leaves_old_or_new_files(campaign, tmp_path, signum):
    setup, truth = _inputs(tmp_path / "inputs", paper_setup())
    folder = tmp_path / "campaign"
    folder.mkdir()
    for name in ("setup.toml", "truth.json", "plane.csv", "edges.csv"):
        (folder / name).write_bytes((campaign / name).read_bytes())
    old = _snapshot(folder)
    reference = tmp_path / "reference"
    args = _simulate_args(setup, truth, reference, "--seed", "3")
    start = time.monotonic()
    assert subprocess.run(_cli(*args), env=_env(), capture_output=True, timeout=120).returncode == 0
    duration = time.monotonic() - start
    new = _snapshot(reference)
    rng = random.Random(15 + signum)
    outcomes = []
    for _ in range(3):
        status, children = _interrupted(_simulate_args(setup, truth, folder, "--seed", "3", "--force"),
                                        rng.uniform(0.3, duration * 1.1), signum)
        state = _snapshot(folder)
        assert state in (old, new), (status, sorted(state))
        outcomes.append(state == new)
        if signum == signal.SIGTERM:
            assert _temporaries(folder) == []
        assert _wait_gone(children) == []
        for name in list(state):      # back to the old campaign for the next round
            (folder / name).unlink()
        for name, data in old.items():
            (folder / name).write_bytes(data)
    # a SIGKILL inside the commit may leave a temporary file: the next commit removes it
    assert main(_simulate_args(setup, truth, folder, "--seed", "3", "--force")) == 0
    assert _temporaries(folder) == []


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_identify_killed_at_random_leaves_old_or_new_results(campaign, tmp_path, signum):
    out = tmp_path / "out"
    out.mkdir()
    (out / "result.json").write_bytes(b"old\n")
    (out / "calibrated.urdf").write_bytes(b"old\n")
    old = _snapshot(out)
    args = _identify(campaign, "--json", str(out / "result.json"), "--urdf", str(out / "calibrated.urdf"))
    start = time.monotonic()
    done = subprocess.run(_cli(*args), env=_env(), capture_output=True, timeout=120)
    assert done.returncode == 0, done.stderr
    duration = time.monotonic() - start
    new = _snapshot(out)
    new_json = json.loads(new["result.json"])
    for name, data in old.items():
        (out / name).write_bytes(data)
    for delay in random.Random(signum).sample([0.3 * duration, 0.7 * duration, 0.95 * duration], 2):
        status, children = _interrupted(args, delay, signum)
        state = _snapshot(out)
        if state != old:
            # the new pair, whole: the json parses and holds the same estimates as the full run
            assert set(state) == set(new)
            assert json.loads(state["result.json"])["parameters"] == new_json["parameters"]
            assert state["calibrated.urdf"] == new["calibrated.urdf"]
        if signum == signal.SIGTERM:
            assert _temporaries(out) == []
        assert _wait_gone(children) == []
        for name, data in old.items():
            (out / name).write_bytes(data)


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_study_workers_die_with_their_parent(tmp_path, signum):
    out = tmp_path / "study"
    out.mkdir()
    (out / "noise.csv").write_text("old\n")
    old = _snapshot(out)
    # enough trials that the study is still running when the signal comes (about 10 s)
    proc = subprocess.Popen(_cli("study", "noise", "--trials", "30", "--workers", "2", "--out", str(out), "--quiet"),
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
        workers = _children(proc.pid)
        time.sleep(0.1)
    assert len(workers) >= 2, "the pool did not start"
    time.sleep(random.Random(signum).uniform(0.2, 2.0))
    assert proc.poll() is None, "the study ended before the signal: nothing was interrupted"
    proc.send_signal(signum)
    proc.wait(timeout=60)
    assert _wait_gone(workers) == [], "workers outlived the parent"
    assert _snapshot(out) == old
    if signum == signal.SIGTERM:
        assert _temporaries(out) == []


# ---- servers: 127.0.0.1 only, stopped with the command -------------------------------------


def _listening(pids: list[int]) -> list[tuple[str, int]]:
    """Listening TCP sockets of the processes ``pids``: (address, port), from /proc."""
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    found = []
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if fields[3] != "0A" or fields[9] not in inodes:
                continue
            address, port = fields[1].split(":")
            if width == 8:
                text = ".".join(str(b) for b in reversed(bytes.fromhex(address)))
            else:
                text = "::" if set(address) == {"0"} else address
            found.append((text, int(port, 16)))
    return found


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGKILL])
def test_view_listens_on_localhost_only_and_stops_with_the_command(campaign, signum):
    require("meshcat")
    proc = subprocess.Popen(_cli("view", "--setup", str(campaign / "setup.toml")), env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "viewer:" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                pytest.fail("view exited before serving")
        assert "http://127.0.0.1:" in line
        servers = _children(proc.pid)
        sockets = _listening(servers)
        assert sockets, "no listening socket"
        assert {address for address, _ in sockets} == {"127.0.0.1"}, sockets
        proc.send_signal(signum)
        proc.wait(timeout=30)
        assert _wait_gone(servers) == [], "the meshcat server outlived the command"
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.slow
def test_identify_view_returns_after_the_fit(campaign, tmp_path):
    require("meshcat")
    done = subprocess.run(_cli(*_identify(campaign, "--view")), env=_env(), capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "viewer: http://127.0.0.1:" in done.stdout


# ---- inputs that used to end in a traceback --------------------------------------------------


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def _csv_field(path: Path, row: int, column: str, value: str) -> None:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    fields = lines[row].split(",")
    fields[header.index(column)] = value
    lines[row] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


TRACEBACK_INPUTS = {
    # name: (corrupt(folder), command kind, words the one line must hold)
    "huge knot": (lambda f: _csv_field(f / "plane.csv", 3, "knot", "99999999999999999999999"),
                  "identify", ("plane.csv", "row 3", "knot")),
    "joint 1e300": (lambda f: _csv_field(f / "plane.csv", 2, "theta1_deg", "1e300"),
                    "identify", ("plane.csv", "row 2", "theta1_deg")),
    "deep truth": (lambda f: (f / "truth.json").write_text("[" * 100000 + "]" * 100000),
                   "simulate", ("truth.json", "nested")),
    "deep result": (lambda f: (f / "truth.json").write_text('{"parameters":' + "[" * 100000 + "]" * 100000 + "}"),
                    "fk", ("truth.json", "nested")),
    "5000 digits": (lambda f: (f / "truth.json").write_text('{"d_x_mm": ' + "9" * 5000 + "}"),
                    "simulate", ("truth.json", "digits")),
    "height -1e999": (lambda f: _edit(f / "setup.toml", "height_mm = -650.0", "height_mm = -1e999"),
                      "identify", ("setup.toml", "plane.height_mm")),
    "knots 100000": (lambda f: _edit(f / "setup.toml", "knots = [4, 4]", "knots = [100000, 100000]"),
                     "simulate", ("setup.toml", "grid.knots")),
    "knots 1000 x 1000": (lambda f: _edit(f / "setup.toml", "knots = [4, 4]", "knots = [1000, 1000]"),
                          "simulate", ("setup.toml", "readings")),
    "samples 1e9": (lambda f: _edit(f / "setup.toml", "samples = 5", "samples = 1000000000"),
                    "simulate", ("setup.toml", "grid.samples")),
    "radius 1e-999": (lambda f: _edit(f / "setup.toml", "radius_mm = 15.0", "radius_mm = 1e-999"),
                      "identify", ("setup.toml", "cylinders[0].radius_mm")),
    "range 1e999": (lambda f: _edit(f / "setup.toml", "range_mm = [30.0, 50.0]", "range_mm = [0.0, 1e999]"),
                    "identify", ("setup.toml", "sensor.range_mm")),
}


def _copy(campaign: Path, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("setup.toml", "truth.json", "plane.csv", "edges.csv"):
        (folder / name).write_bytes((campaign / name).read_bytes())
    return folder


@pytest.mark.parametrize("name", list(TRACEBACK_INPUTS))
def test_bounded_inputs_give_one_line_and_status_2(campaign, tmp_path, capsys, name):
    corrupt, kind, words = TRACEBACK_INPUTS[name]
    folder = _copy(campaign, tmp_path / "in")
    corrupt(folder)
    out = tmp_path / "out"
    if kind.startswith("simulate"):
        args = _simulate_args(folder / "setup.toml", folder / "truth.json", out)
    elif kind == "fk":
        args = ["fk", "0", "0", "0", "--result", str(folder / "truth.json")]
    else:
        args = _identify(folder, "--json", str(out / "result.json"))
    capsys.readouterr()
    assert main(args) == 2
    line = _one_line(capsys.readouterr().err)
    for word in words:
        assert word in line, (word, line)
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("args", [["fk", "1e300", "0", "0"], ["fk", "170", "0", "0"],
                                  ["ik", "1e300", "0", "0"], ["ik", "0", "0", "-5000"]])
def test_fk_and_ik_refuse_what_no_delta_reaches_in_one_line(capsys, args):
    assert main(args) == 2
    _one_line(capsys.readouterr().err)


def test_unknown_combine_mode_and_plan_off_the_delta_are_input_errors(campaign, tmp_path, capsys):
    from identification.delta4.plane_stage import PlaneStage
    from identification.delta4.procedure import campaign_planner, campaign_robot
    from identification.delta4.setup import load_setup

    setup = load_setup(campaign / "setup.toml")
    with pytest.raises(IdentificationError) as caught:
        PlaneStage(None, [], setup.plane_height, combine="median")
    assert not isinstance(caught.value, SolverError)
    assert "median" in str(caught.value) and "paper" in str(caught.value)
    urdf = tmp_path / "arm.urdf"
    urdf.write_text('<robot name="arm"><link name="base"/></robot>\n')
    folder = _copy(campaign, tmp_path / "arm")
    _edit(folder / "setup.toml", 'model = "delta4"', f'model = "{urdf}"')
    other = load_setup(folder / "setup.toml")
    with pytest.raises(IdentificationError) as caught:
        campaign_planner(other, campaign_robot(setup))
    assert not isinstance(caught.value, SolverError) and "robot.model" in str(caught.value)
    capsys.readouterr()
    assert main(["plan", "--setup", str(folder / "setup.toml")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "arm.urdf" in err.strip().splitlines()[-1]


def test_a_plane_250_mm_off_is_absorbed_named_and_refused_under_strict(campaign, tmp_path, capsys):
    """The plane stated 250 mm below where it is: the trial steps that take the laser's readings out
    of the robot's reach are rejected, and the fit ends where the base sinks by as much (d_z_mm
    about -250 mm). That answer is not returned silently: d_z_mm is named as far outside the
    set-up's error range, the edges as impossible there with plane.height_mm to check, and
    --strict refuses it."""
    folder = _copy(campaign, tmp_path / "in")
    _edit(folder / "setup.toml", "height_mm = -650.0", "height_mm = -900.0")
    capsys.readouterr()
    assert main(_identify(folder, "--json", str(tmp_path / "r.json"))) == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["parameters"]["d_z_mm"] == pytest.approx(-250.0, abs=5.0)
    assert any(w.startswith("d_z_mm = -24") and "far outside the error range the set-up allows" in w
               for w in result["warnings"])
    assert any("the readings are impossible there; check plane.height_mm" in w for w in result["warnings"])
    capsys.readouterr()
    assert main(_identify(folder, "--strict")) == 3
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("delta-calib: error: --strict: ") and "check plane.height_mm" in line


# ---- confident wrong answers: warnings, and --strict -----------------------------------------


def _mis_set_plane(folder: Path) -> None:
    _edit(folder / "setup.toml", "height_mm = -650.0", "height_mm = -600.0")


def _duplicated_cylinder(folder: Path) -> None:
    text = (folder / "setup.toml").read_text()
    first = text.index("[[cylinders]]")
    second = text.index("[[cylinders]]", first + 1)
    (folder / "setup.toml").write_text(text[:second] + text[first:second] + text[second:])


def _identical_distances(folder: Path) -> None:
    lines = (folder / "plane.csv").read_text().splitlines()
    rows = [line.rsplit(",", 1)[0] + ",40.0" for line in lines[1:]]
    (folder / "plane.csv").write_text("\n".join([lines[0], *rows]) + "\n")


def _other_campaign_edges(folder: Path) -> None:
    other = {**TRUTH, "delta_x_deg": -0.5, "theta1_off_deg": 0.8, "theta2_off_deg": -0.6, "d_x_mm": -4.0}
    setup, truth = _inputs(folder / "other", truth=other)
    assert main(_simulate_args(setup, truth, folder / "other", "--seed", "11")) == 0
    (folder / "edges.csv").write_bytes((folder / "other" / "edges.csv").read_bytes())


def _hundred_times_the_noise(folder: Path) -> None:
    # readings 100 times noisier than the design would leave the sensor's range; the same
    # mismatch is a set-up stating a noise 100 times below the readings'
    setup = folder / "setup.toml"
    lines = []
    for line in setup.read_text().splitlines():
        key, _, value = line.partition(" = ")
        if key in ("noise_mm", "edge_noise_deg"):
            line = f"{key} = {float(value) / 100.0!r}"
        lines.append(line)
    setup.write_text("\n".join(lines) + "\n")


WRONG_ANSWERS = {
    # name: (corrupt(folder), words one warning must hold)
    "plane mis-set by 50 mm": (_mis_set_plane, ("d_z_mm", "plane.height_mm", "outside its range")),
    "duplicated cylinder": (_duplicated_cylinder, ("misfit", "stage 2")),
    "edges of another campaign": (_other_campaign_edges, ("misfit", "stage 2")),
    "identical distances": (_identical_distances, ("identical",)),
    "100x the design noise": (_hundred_times_the_noise, ("misfit", "stage 1")),
}


@pytest.mark.parametrize("name", list(WRONG_ANSWERS))
def test_wrong_answers_warn_and_strict_exits_3(campaign, tmp_path, capsys, name):
    corrupt, words = WRONG_ANSWERS[name]
    folder = _copy(campaign, tmp_path / "in")
    corrupt(folder)
    out = tmp_path / "result.json"
    capsys.readouterr()
    assert main(_identify(folder, "--json", str(out))) == 0
    warnings = [w for w in json.loads(out.read_text())["checks"]]
    assert any(all(word in w for word in words) for w in warnings), warnings
    out.unlink()
    capsys.readouterr()
    assert main(_identify(folder, "--json", str(out), "--strict")) == 3
    assert "--strict" in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_identical_readings_without_a_stated_noise_give_no_std_of_zero(campaign, tmp_path, capsys):
    folder = _copy(campaign, tmp_path / "in")
    _identical_distances(folder)
    lines = [line for line in (folder / "setup.toml").read_text().splitlines()
             if not line.startswith(("noise_mm", "edge_noise_deg"))]
    (folder / "setup.toml").write_text("\n".join(lines) + "\n")
    out = tmp_path / "result.json"
    assert main(_identify(folder, "--json", str(out), edges=False)) == 0
    result = json.loads(out.read_text())
    assert all(result["std"][k] is None for k in ("d_z_mm", "delta_x_deg", "theta1_off_deg"))
    assert any("cannot be estimated" in w for w in result["checks"]), result["checks"]
    assert main(_identify(folder, "--strict", edges=False)) == 3


def test_the_clean_campaign_passes_every_check(campaign, tmp_path):
    out = tmp_path / "result.json"
    assert main(_identify(campaign, "--json", str(out))) == 0
    result = json.loads(out.read_text())
    assert result["checks"] == []
    for stage in ("plane", "edges"):
        test = result["misfit"][stage]["residuals"]
        assert 1e-3 < test["p_value"] < 1 - 1e-3
        assert test["dof"] > 0


# ---- honest std: Monte Carlo, sensor mounted off-nominal -------------------------------------


@pytest.mark.slow
def test_reported_std_match_the_monte_carlo_spread_with_an_off_nominal_sensor():
    from delta_pin.calibration_parameters import to_si
    from identification.delta4.edge_stage import EDGE_KEYS
    from identification.delta4.noise_models import NoiseModel
    from identification.delta4.plane_stage import PLANE_KEYS
    from identification.delta4.procedure import (
        calibrate,
        calibration_kinematics,
        campaign_planner,
        campaign_robot,
    )
    from identification.delta4.simulator import simulate_edges, simulate_plane

    truth = {**TRUTH, "sensor_delta_x_deg": 0.1}
    distance, joint = NoiseModel(0.1e-3, "gaussian"), NoiseModel(math.radians(0.05), "gaussian")
    setup = dataclasses.replace(_small_setup((6, 6), 10), sensor_noise=distance.std, edge_noise=joint.std)
    robot = campaign_robot(setup)
    true = calibration_kinematics(robot, setup)
    true.set_parameters(to_si(truth))
    identified = calibration_kinematics(robot, setup)
    stage1 = {k: truth.get(k, 0.0) for k in PLANE_KEYS}
    plane_planner, edge_planner = campaign_planner(setup, robot), campaign_planner(setup, robot, stage1)
    ratios: dict[str, list[float]] = {"plane": [], "edges": []}
    for trial in range(40):
        rng = np.random.default_rng([15, trial])
        plane = simulate_plane(true, setup, plane_planner, rng, distance)
        edges = simulate_edges(true, setup, edge_planner, rng, joint)
        result = calibrate(identified, setup, plane, edges)
        for stage, keys in (("plane", PLANE_KEYS), ("edges", EDGE_KEYS)):
            ratios[stage] += [(result.parameters[k] - truth.get(k, 0.0)) / result.std[k] for k in keys]
    for stage, values in ratios.items():
        rms = math.sqrt(np.mean(np.square(values)))
        assert abs(rms - 1.0) < 0.15, (stage, rms)
