"""Data loss and bad input found by a hostile-user probe: outputs never replace inputs, numbers are
checked where they are parsed, inputs are regular files of a bounded size, and two commands that
gave a traceback or a confident wrong answer (``plan --project`` on an unobservable pair,
``compare`` across robots) say what is wrong.

Each test checks against something the code under test does not compute: the bytes the files held
before, the file system's own view of links, FIFOs and inodes, and a fit that must not have run.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from identification.cli import main
from identification.outputs import atomic_output
from identification.outputs.atomic_output import OutputError, OutputSet

ROOT = Path(__file__).resolve().parent.parent


def _example(name: str, folder: Path) -> Path:
    target = folder / name
    shutil.copytree(ROOT / "examples" / name, target)
    subprocess.run([sys.executable, str(target / "generate_data.py"), "--out", str(target)], check=True,
                   capture_output=True)
    return target


@pytest.fixture(scope="module")
def ur5(tmp_path_factory, ur5_urdf) -> Path:
    """The shipped UR5 example, its data generated."""
    return _example("ur5", tmp_path_factory.mktemp("examples"))


@pytest.fixture(scope="module")
def printer(tmp_path_factory) -> Path:
    """The shipped linear delta printer example, its data generated."""
    return _example("linear_delta_printer", tmp_path_factory.mktemp("examples"))


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    """A Delta 4 campaign as ``demo --out demo`` writes it."""
    folder = tmp_path_factory.mktemp("campaign") / "demo"
    assert main(["demo", "--out", str(folder), "--quiet"]) == 0
    return folder


@pytest.fixture
def no_work(monkeypatch):
    """Every fit and simulation fails the test: the checks must come before any work."""
    from identification.delta4 import commands as delta4_commands
    from identification.delta4 import procedure
    from identification.project.problem import CalibrationProblem

    def forbidden(*args, **kwargs):
        raise AssertionError("the command worked before it checked its outputs")

    monkeypatch.setattr(CalibrationProblem, "solve", forbidden)
    monkeypatch.setattr(procedure, "calibrate", forbidden)
    monkeypatch.setattr(delta4_commands, "_simulate", forbidden)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ---- outputs never replace inputs ------------------------------------------------------------


PROJECT_PROBES = {
    # name: (example, project, extra options, the option and the file the one line names)
    "report onto the data": ("ur5", "tracker.toml", ["--report", "tracker.csv"], "--report tracker.csv"),
    "json onto the project": ("ur5", "tracker.toml", ["--json", "tracker.toml"], "--json tracker.toml"),
    "urdf onto the robot's URDF": ("ur5", "tracker.toml", ["--urdf", "ur5_robot.urdf"], "--urdf ur5_robot.urdf"),
    "export onto the probes": ("linear_delta_printer", "calibration.toml",
                               ["--export", "klipper", "--export-out", "probe.csv", "--homed-height-mm", "300"],
                               "--export-out probe.csv"),
    "two outputs, one file": ("ur5", "tracker.toml", ["--json", "out.json", "--report", "out.json"],
                              "--report out.json"),
}


@pytest.mark.parametrize("name", list(PROJECT_PROBES))
def test_calibrate_refuses_an_output_onto_an_input_before_the_fit(ur5, printer, monkeypatch, capsys, no_work, name):
    example, project, extra, named = PROJECT_PROBES[name]
    folder = {"ur5": ur5, "linear_delta_printer": printer}[example]
    monkeypatch.chdir(folder)
    before = _snapshot(folder)
    assert main(["calibrate", project, "--drop-unobservable", "--quiet", *extra]) == 2
    line = _one_line(capsys.readouterr().err)
    assert named in line, line
    assert _snapshot(folder) == before


#: Options a fit cannot make right: (example, extra options, what the one line names).
BEFORE_THE_FIT = {
    "json into a missing folder": ("ur5", ["--json", "missing/result.json"], "--json missing/result.json"),
    "urdf into a missing folder": ("ur5", ["--urdf", "missing/ur5.urdf"], "--urdf missing/ur5.urdf"),
    "report into a missing folder": ("ur5", ["--report", "missing/report.html"], "--report missing/report.html"),
    "export on a robot that is not a printer": (
        "ur5", ["--export", "klipper", "--export-out", "printer.cfg", "--homed-height-mm", "300"], "--export klipper"),
    "export-out without export": ("printer", ["--export-out", "printer.cfg"], "--export-out without --export"),
    "homed height without export": ("printer", ["--homed-height-mm", "300"], "--homed-height-mm without --export"),
    "export into a missing folder": (
        "printer", ["--export", "rrf", "--export-out", "missing/config.g", "--homed-height-mm", "300"],
        "--export-out missing/config.g"),
    "more folds than poses": ("ur5", ["--folds", "51"], "--folds 51"),
    "a bootstrap of one refit": ("ur5", ["--bootstrap", "1"], "--bootstrap 1"),
}


@pytest.mark.parametrize("name", list(BEFORE_THE_FIT))
def test_calibrate_checks_every_option_before_the_fit(ur5, printer, monkeypatch, capsys, no_work, name):
    example, extra, named = BEFORE_THE_FIT[name]
    folder = {"ur5": ur5, "printer": printer}[example]
    project = "tracker.toml" if example == "ur5" else "calibration.toml"
    monkeypatch.chdir(folder)
    before = sorted(p.name for p in folder.iterdir())
    status = main(["calibrate", project, "--drop-unobservable", *extra])
    captured = capsys.readouterr()
    assert status == 2, captured
    assert named in _one_line(captured.err)
    # the project's one line, then nothing: no fit ran (no_work), none was printed
    assert not any(line.startswith(("fit:", "evaluation")) for line in captured.out.splitlines())
    assert "evaluation" not in captured.err
    assert sorted(p.name for p in folder.iterdir()) == before


def test_identify_and_view_refuse_to_write_over_the_campaign(demo, monkeypatch, capsys, no_work):
    monkeypatch.chdir(demo.parent)
    before = _snapshot(demo)
    assert main(["identify", "--setup", "demo/setup.toml", "--plane", "demo/plane.csv", "--edges", "demo/edges.csv",
                 "--json", "demo/plane.csv", "--quiet"]) == 2
    assert "--json demo/plane.csv: is an input" in _one_line(capsys.readouterr().err)
    assert main(["view", "--setup", "demo/setup.toml", "--html", "demo/setup.toml"]) == 2
    assert "--html demo/setup.toml: is an input" in _one_line(capsys.readouterr().err)
    assert main(["simulate", "--setup", "demo/setup.toml", "--truth", "demo/truth.json", "--out",
                 "demo/setup.toml"]) == 2
    assert "--out demo/setup.toml: is a file, not a folder" in _one_line(capsys.readouterr().err)
    assert _snapshot(demo) == before


def test_plan_replaces_a_campaign_only_whole_and_only_with_force(demo, tmp_path, capsys):
    campaign = tmp_path / "demo"
    shutil.copytree(demo, campaign)
    (campaign / "notes.txt").write_text("mine\n")
    before = _snapshot(campaign)
    assert main(["plan", "--setup", str(campaign / "setup.toml"), "--out", str(campaign), "--quiet"]) == 2
    assert "already holds a campaign" in _one_line(capsys.readouterr().err)
    assert _snapshot(campaign) == before
    assert main(["plan", "--setup", str(campaign / "setup.toml"), "--out", str(campaign), "--quiet", "--force"]) == 0
    after = _snapshot(campaign)
    # a new campaign: its setup.toml and nothing of the old readings and results; the user's file kept
    assert set(after) == {"setup.toml", "notes.txt"}
    assert after["notes.txt"] == b"mine\n" and after["setup.toml"] != before["setup.toml"]
    assert b"knots_mm" in after["setup.toml"]


def test_simulate_in_place_needs_force_and_then_rewrites_the_campaign_from_what_it_read(demo, tmp_path, capsys):
    campaign = tmp_path / "demo"
    shutil.copytree(demo, campaign)
    before = _snapshot(campaign)
    argv = ["simulate", "--setup", str(campaign / "setup.toml"), "--truth", str(campaign / "truth.json"),
            "--out", str(campaign), "--seed", "5"]
    assert main(argv) == 2
    assert "already holds a campaign" in _one_line(capsys.readouterr().err)
    assert _snapshot(campaign) == before
    assert main([*argv, "--force"]) == 0
    after = _snapshot(campaign)
    assert set(after) == {"setup.toml", "truth.json", "plane.csv", "edges.csv"}   # the old result.json went
    assert json.loads(after["truth.json"]) == json.loads(before["truth.json"])
    assert after["plane.csv"] != before["plane.csv"]


def test_the_study_files_the_command_claims_are_the_ones_the_studies_write():
    import re

    from identification.delta4.commands import _STUDY_FILES

    source = "".join(p.read_text() for p in sorted((ROOT / "identification/delta4/studies").glob("*.py")))
    written = set(re.findall(r'out_dir / "([^"]+)"', source))
    # and the paper page's folder paper/, replaced whole rather than claimed as a file
    assert written == {name for names in _STUDY_FILES.values() for name in names} | {"paper"}


@pytest.mark.parametrize("argv", [["calibrate", "{fifo}"], ["plan", "--project", "{fifo}"],
                                  ["simulate", "--setup", "{fifo}", "--truth", "{fifo}", "--out", "{out}"],
                                  ["compare", "{fifo}", "{fifo}"]])
def test_a_fifo_given_as_a_project_a_setup_or_a_result_never_blocks(tmp_path, argv):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    done = _run([a.format(fifo=fifo, out=tmp_path / "out") for a in argv], timeout=60.0)
    assert done.returncode == 2, done.stderr
    assert f"{fifo}: is a FIFO" in _one_line(done.stderr)


def test_a_report_the_demo_would_write_as_its_own_setup_is_refused(tmp_path, capsys, no_work):
    assert main(["demo", "--out", str(tmp_path / "d"), "--report", str(tmp_path / "d" / "setup.toml")]) == 2
    assert "is the campaign's setup.toml, which --out writes" in _one_line(capsys.readouterr().err)
    assert main(["demo", "--out", str(tmp_path / "d"), "--report", str(tmp_path / "d" / "sub" / "r.html")]) == 2
    assert "lies inside" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "d").exists()


def test_an_output_through_a_symbolic_link_goes_to_its_target_and_the_link_stays(demo, tmp_path, capsys):
    target = tmp_path / "store" / "result.json"
    target.parent.mkdir()
    target.write_text("old\n")
    link = tmp_path / "result.json"
    link.symlink_to(target)
    dangling = tmp_path / "report.html"
    dangling.symlink_to(tmp_path / "store" / "report.html")
    assert main(["identify", "--setup", str(demo / "setup.toml"), "--plane", str(demo / "plane.csv"), "--quiet",
                 "--json", str(link), "--report", str(dangling)]) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text())["parameters"]
    assert dangling.is_symlink() and (tmp_path / "store" / "report.html").read_text().startswith("<!")


def test_a_link_or_a_hard_link_to_an_input_is_the_input(demo, tmp_path, capsys, no_work):
    (tmp_path / "alias.csv").symlink_to(demo / "plane.csv")
    os.link(demo / "edges.csv", tmp_path / "hard.csv")
    before = _snapshot(demo)
    for output in ("alias.csv", "hard.csv"):
        assert main(["identify", "--setup", str(demo / "setup.toml"), "--plane", str(demo / "plane.csv"),
                     "--edges", str(demo / "edges.csv"), "--quiet", "--json", str(tmp_path / output)]) == 2
        assert f"--json {tmp_path / output}: is an input" in _one_line(capsys.readouterr().err)
    assert _snapshot(demo) == before


def test_outputs_onto_a_device_a_fifo_or_a_folder_are_refused(demo, tmp_path, capsys, no_work):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for target, kind in (("/dev/null", "a character device"), (str(fifo), "a FIFO"), (str(tmp_path), "a folder")):
        assert main(["identify", "--setup", str(demo / "setup.toml"), "--plane", str(demo / "plane.csv"), "--quiet",
                     "--urdf", target]) == 2
        assert f"--urdf {target}: is {kind}" in _one_line(capsys.readouterr().err)
    assert Path("/dev/null").is_char_device() and fifo.is_fifo()


def test_an_output_set_refuses_what_it_was_told_it_reads(tmp_path):
    data = tmp_path / "data.csv"
    data.write_text("x\n")
    out = OutputSet()
    out.add_input(data, "the data")
    with pytest.raises(OutputError, match="--json .*data.csv: is an input of this command"):
        out.claim_file("--json", data)
    out.claim_file("--json", tmp_path / "r.json")
    with pytest.raises(OutputError, match="is also the output of --json"):
        out.claim_folder("--out", tmp_path / "r.json")
    with pytest.raises(OutputError, match="is an input"), out:       # checked again when added
        out.add_text(data, "lost\n")
    assert data.read_text() == "x\n"
    folder = OutputSet()
    folder.add_input(tmp_path / "data.csv", "the data")
    with pytest.raises(OutputError, match="give --force"):
        folder.claim_folder("--out", tmp_path, replaces=("data.csv",))
    assert folder.claim_folder("--out", tmp_path, replaces=("data.csv",), force=True) == tmp_path.resolve()


def _full_disk(monkeypatch) -> None:
    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic_output, "_write_all", full)


def test_a_study_that_fails_on_a_full_disk_leaves_no_folder(ur5, tmp_path, monkeypatch, capsys):
    _full_disk(monkeypatch)
    out = tmp_path / "new" / "study"
    assert main(["study", "noise", "--project", str(ur5 / "camera.toml"), "--trials", "2", "--out", str(out),
                 "--quiet"]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


def test_a_delta_study_that_fails_on_a_full_disk_leaves_no_folder(tmp_path, monkeypatch):
    import dataclasses

    from identification.delta4.setup import paper_setup
    from identification.delta4.studies import runner

    _full_disk(monkeypatch)
    monkeypatch.setitem(runner.STUDIES, "noise", lambda setup, folder, *rest: (
        runner._write_text(folder / "noise.csv", "a\n"), folder / "noise.csv")[1])
    setup = dataclasses.replace(paper_setup())
    with pytest.raises(OutputError, match="No space left"):
        runner.run_study("noise", setup, tmp_path / "study", trials=2)
    assert list(tmp_path.iterdir()) == []


# ---- numbers checked where they are parsed -----------------------------------------------------


def _parse_fails(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


NUMERIC_PROBES = [
    # (argv before the bad value, option, bad value, class)
    (["demo", "--seed"], "--seed", "-1", "negative"),
    (["simulate", "--setup", "s", "--truth", "t", "--out", "o", "--seed"], "--seed", "-1", "negative"),
    (["calibrate", "p.toml", "--seed"], "--seed", "-1", "negative"),
    (["study", "noise", "--out", "o", "--seed"], "--seed", "-1", "negative"),
    (["identify", "--setup", "s", "--seed"], "--seed", "-1", "negative"),
    (["plan", "--project", "p.toml", "--seed"], "--seed", "-3", "negative"),
    (["calibrate", "p.toml", "--restarts"], "--restarts", "-1", "negative"),
    (["calibrate", "p.toml", "--bootstrap"], "--bootstrap", "-1", "negative"),
    (["plan", "--project", "p.toml", "--candidates"], "--candidates", "-1", "negative"),
    (["plan", "--project", "p.toml", "--poses"], "--poses", "0", "negative"),
    (["study", "noise", "--out", "o", "--trials"], "--trials", "1", "negative"),
    (["study", "noise", "--out", "o", "--workers"], "--workers", "0", "negative"),
    (["simulate", "--setup", "s", "--truth", "t", "--out", "o", "--noise-mm"], "--noise-mm", "-0.1", "negative"),
    (["plan", "--setup", "s", "--prior-scale"], "--prior-scale", "-1", "negative"),
    (["plan", "--setup", "s", "--half-extent-mm"], "--half-extent-mm", "2000", "negative"),
    (["compare", "a", "b", "--threshold"], "--threshold", "0", "negative"),
    (["calibrate", "p.toml", "--validate"], "--validate", "1", "negative"),
    (["calibrate", "p.toml", "--export", "rrf", "--export-out", "x", "--homed-height-mm"], "--homed-height-mm",
     "nan", "non-finite"),
    (["calibrate", "p.toml", "--validate"], "--validate", "nan", "non-finite"),
    (["simulate", "--setup", "s", "--truth", "t", "--out", "o", "--edge-noise-deg"], "--edge-noise-deg", "inf",
     "non-finite"),
    (["plan", "--setup", "s", "--time-budget"], "--time-budget", "nan", "non-finite"),
    (["compare", "a", "b", "--threshold"], "--threshold", "inf", "non-finite"),
    (["ik", "0", "0", "-550", "--theta4"], "--theta4", "nan", "non-finite"),
    (["fk", "0", "0"], "t3", "nan", "non-finite"),
    (["calibrate", "p.toml", "--seed"], "--seed", "1.5", "wrong type"),
    (["calibrate", "p.toml", "--restarts"], "--restarts", "two", "wrong type"),
    (["study", "noise", "--out", "o", "--trials"], "--trials", "1e3", "wrong type"),
    (["plan", "--project", "p.toml", "--candidates"], "--candidates", "4" * 40, "wrong type"),
    (["calibrate", "p.toml", "--validate"], "--validate", "a quarter", "wrong type"),
    (["calibrate", "p.toml", "--export", "rrf", "--export-out", "x", "--homed-height-mm"], "--homed-height-mm",
     "300mm", "wrong type"),
]


@pytest.mark.parametrize(("argv", "option", "value", "kind"), NUMERIC_PROBES,
                         ids=[f"{a[0]} {o} {v} ({k})" for a, o, v, k in NUMERIC_PROBES])
def test_numeric_options_are_checked_where_they_are_parsed(capsys, argv, option, value, kind):
    line = _parse_fails([*argv, value], capsys)
    assert f"argument {option}" in line, line
    word = {"negative": "out of range", "non-finite": "not finite", "wrong type": "is not"}[kind]
    assert word in line or (kind == "negative" and "negative" in line), line


def test_the_defaults_and_good_values_still_parse():
    from identification.cli import _parser

    args = _parser().parse_args(["calibrate", "p.toml", "--seed", "0", "--restarts", "0", "--bootstrap", "3",
                                 "--validate", "0.25", "--export", "klipper", "--export-out", "x",
                                 "--homed-height-mm", "300"])
    assert (args.seed, args.restarts, args.bootstrap, args.validate, args.homed_height_mm) == (0, 0, 3, 0.25, 300.0)
    args = _parser().parse_args(["plan", "--project", "p.toml", "--candidates", "0"])
    assert (args.candidates, args.poses, args.seed) == (0, None, 0)
    args = _parser().parse_args(["simulate", "--setup", "s", "--truth", "t", "--out", "o", "--noise-mm", "0"])
    assert (args.noise_mm, args.edge_noise_deg, args.seed) == (0.0, 0.05, 1)


def test_a_nan_homed_height_never_reaches_the_firmware_file(printer, tmp_path, capsys):
    out = tmp_path / "printer.cfg"
    _parse_fails(["calibrate", str(printer / "calibration.toml"), "--export", "marlin", "--export-out", str(out),
                  "--homed-height-mm", "nan"], capsys)
    assert not out.exists()
    # a namespace built in code, past argparse, is refused by the export's own check
    import argparse

    from identification.errors import SetupError
    from identification.linear_delta.calibrate_output import FIRMWARE_EXPORT
    from identification.project.project_file import load_project

    args = argparse.Namespace(export="marlin", export_out=str(out), homed_height_mm=float("nan"))
    with pytest.raises(SetupError, match="--homed-height-mm nan"):
        FIRMWARE_EXPORT.check(args, load_project(printer / "calibration.toml"))


# ---- inputs: regular files of a bounded size, never echoed -----------------------------------------


def _project_with_data(ur5: Path, folder: Path, data: str) -> Path:
    text = (ur5 / "tracker.toml").read_text().replace('data = "tracker.csv"', f'data = "{data}"')
    text = text.replace('model = "ur5_robot.urdf"', f'model = "{ur5 / "ur5_robot.urdf"}"')
    project = folder / "tracker.toml"
    project.write_text(text)
    return project


def _run(args: list[str], timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "identification.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


@pytest.mark.parametrize("special", ["/dev/zero", "fifo", "folder"])
def test_a_data_file_that_is_not_a_regular_file_is_refused_at_once(ur5, tmp_path, special):
    path = {"/dev/zero": "/dev/zero", "fifo": str(tmp_path / "fifo"), "folder": str(tmp_path)}[special]
    if special == "fifo":
        os.mkfifo(path)
    project = _project_with_data(ur5, tmp_path, path)
    done = _run(["calibrate", str(project), "--quiet"], timeout=60.0)   # /dev/zero and a FIFO never end a read
    assert done.returncode == 2, done.stderr
    line = _one_line(done.stderr)
    assert path in line and ("not a regular file" in line or "is a folder" in line), line


def test_a_file_above_the_size_limit_is_refused_before_it_is_read(ur5, tmp_path, monkeypatch, capsys):
    from identification.outputs import text_files

    limit = max((ur5 / name).stat().st_size for name in ("tracker.toml", "ur5_robot.urdf", "tracker.csv"))
    big = tmp_path / "big.csv"
    big.write_bytes((ur5 / "tracker.csv").read_bytes() + b"\n" * limit)    # blank lines: valid, and too many
    monkeypatch.setattr(text_files, "MAX_FILE_BYTES", limit)
    assert main(["calibrate", str(_project_with_data(ur5, tmp_path, str(big))), "--quiet"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(big) in line and "larger than" in line


SECRET = "hunter2-TOKEN-5f3a"


@pytest.mark.parametrize("where", ["calibrate data", "calibrate project", "identify plane", "identify edges",
                                   "simulate setup", "simulate truth", "fk result", "compare"])
def test_an_error_never_quotes_a_file_given_by_mistake(ur5, demo, tmp_path, capsys, where):
    secret = tmp_path / "secret.txt"
    secret.write_text(f"API_KEY={SECRET},user=root\npassword={SECRET}\n")
    s, d = str(secret), str(demo)
    argv = {
        "calibrate data": ["calibrate", str(_project_with_data(ur5, tmp_path, s)), "--quiet"],
        "calibrate project": ["calibrate", s, "--quiet"],
        "identify plane": ["identify", "--setup", f"{d}/setup.toml", "--plane", s, "--quiet"],
        "identify edges": ["identify", "--setup", f"{d}/setup.toml", "--edges", s, "--quiet"],
        "simulate setup": ["simulate", "--setup", s, "--truth", f"{d}/truth.json", "--out", str(tmp_path / "o")],
        "simulate truth": ["simulate", "--setup", f"{d}/setup.toml", "--truth", s, "--out", str(tmp_path / "o")],
        "fk result": ["fk", "0", "0", "0", "--result", s],
        "compare": ["compare", f"{d}/result.json", s],
    }[where]
    assert main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert s in line and SECRET not in line and "API_KEY" not in line, line


def test_a_misspelt_column_is_still_named(ur5, tmp_path, capsys):
    data = tmp_path / "data.csv"
    data.write_text((ur5 / "tracker.csv").read_text().replace("x_mm", "x_mn", 1))
    assert main(["calibrate", str(_project_with_data(ur5, tmp_path, str(data))), "--quiet"]) == 2
    # a column the project does not read is ignored; the missing one is named with the one like it
    assert "missing column 'x_mm' (the file has 'x_mn', ignored" in _one_line(capsys.readouterr().err)


# ---- plan --project plans what is observable; compare stays within one robot --------------------------


def test_plan_project_on_the_ur5_example_names_what_it_cannot_plan(ur5, capsys):
    assert main(["calibrate", str(ur5 / "tracker.toml"), "--drop-unobservable", "--quiet"]) == 0
    dropped = [line for line in capsys.readouterr().out.splitlines() if line.startswith("dropped: ")]
    assert dropped == ["dropped: shoulder_pan_joint_off_deg absorbed by delta_z_deg"]
    assert main(["plan", "--project", str(ur5 / "tracker.toml"), "--candidates", "100", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "not planned: shoulder_pan_joint_off_deg absorbed by delta_z_deg" in out
    table = [line.split()[0] for line in out.splitlines() if line.endswith(tuple("0123456789")) and "_" in line]
    assert "shoulder_pan_joint_off_deg" not in table and "delta_z_deg" in table


def test_the_plan_lowers_the_bound_of_what_it_plans(ur5):
    from identification.project.planning import plan_poses
    from identification.project.project_file import load_project

    plan = plan_poses(load_project(ur5 / "tracker.toml"), 20, 200, seed=1)
    assert [c.key for c in plan.dropped] == ["shoulder_pan_joint_off_deg"]
    assert "shoulder_pan_joint_off_deg" not in plan.bound_plan
    # the greedy D-optimal choice beats the file's own first 20 rows on log det, its objective
    assert plan.log_det_plan > plan.log_det_data


def test_compare_refuses_results_of_different_robots(ur5, demo, tmp_path, capsys):
    ur5_result = tmp_path / "ur5.json"
    assert main(["calibrate", str(ur5 / "tracker.toml"), "--drop-unobservable", "--quiet",
                 "--json", str(ur5_result)]) == 0
    capsys.readouterr()
    assert main(["compare", str(demo / "result.json"), str(ur5_result)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"{ur5_result}: is a result of another robot than {demo / 'result.json'}" in line
    assert "theta1_off_deg" in line and "shoulder_pan_joint_off_deg" in line
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"parameters": {"rod_mm": 1.0}}))
    only = tmp_path / "only.json"
    only.write_text(json.dumps({"parameters": {"d_x_mm": 1.0}}))
    assert main(["compare", str(only), str(other)]) == 2
    assert "shares no parameter key" in _one_line(capsys.readouterr().err)
    # one robot, two runs: compared as before
    assert main(["compare", str(ur5_result), str(ur5_result)]) == 0
    assert "all 14 keys agree" in capsys.readouterr().out
