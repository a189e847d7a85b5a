"""Studies on dask.distributed: the same CSV whatever runs the trials, and no process left behind.

Every trial draws from its own generator seeded by ``(seed, point, trial)`` and the results are
gathered in task order, so one worker process, two, and a dask cluster of one or two workers
must write byte-identical CSVs. The reference is the study run in this process's own pool of
one worker.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import sys

import pytest

from conftest import require
from identification import cli
from identification.delta4.cramer_rao import with_grid
from identification.delta4.setup import paper_setup, render_setup
from identification.delta4.studies.runner import dask_executor, run_study
from identification.errors import EXIT_INPUT, IdentificationError

TRIALS = 2


def _small_setup():
    """The paper's set-up on a 4 x 4 grid of 10 readings: a noise study of seconds."""
    return with_grid(paper_setup(), knots=(4, 4), samples=10)


def _children() -> set[int]:
    """This process's live descendants, less multiprocessing's resource tracker (one per parent,
    started by the first spawned process, ending with the parent: not a worker)."""
    psutil = require("psutil", 'pip install "delta-pin[distributed]"')
    alive = set()
    for child in psutil.Process().children(recursive=True):
        try:
            if child.status() == psutil.STATUS_ZOMBIE or "resource_tracker" in " ".join(child.cmdline()):
                continue
        except psutil.NoSuchProcess:
            continue
        alive.add(child.pid)
    return alive


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> bytes:
    folder = tmp_path_factory.mktemp("one-worker")
    return run_study("noise", _small_setup(), folder, trials=TRIALS, seed=3, workers=1).read_bytes()


def test_the_reference_study_is_noisy_and_noise_free_where_it_should_be(reference):
    rows = list(csv.DictReader(io.StringIO(reference.decode())))
    assert len(rows) == 6 * 6 + 6 * 3
    for row in rows:
        error = abs(float(row["mean"]) - float(row["truth"]))
        if float(row["noise_amplitude"]) == 0.0:
            assert error < 1e-6 and float(row["std"]) < 1e-6, row
        else:
            # a real spread, within a few bounds of the truth (2 trials: a loose check)
            assert float(row["std"]) > 0.0 and error < 10.0 * float(row["crb_std"]) + 1e-9, row


def test_two_worker_processes_write_the_same_csv_as_one(reference, tmp_path):
    path = run_study("noise", _small_setup(), tmp_path, trials=TRIALS, seed=3, workers=2)
    assert path.read_bytes() == reference


def test_cli_study_on_a_scheduler_address_matches_and_leaves_no_process(reference, tmp_path, capsys):
    distributed = require("distributed", 'pip install "delta-pin[distributed]"')
    before = _children()
    setup_path = tmp_path / "setup.toml"
    setup_path.write_text(render_setup(_small_setup(), setup_path))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        status = cli.main(["study", "noise", "--setup", str(setup_path), "--out", str(tmp_path / "out"),
                           "--trials", str(TRIALS), "--seed", "3", "--scheduler", cluster.scheduler_address,
                           "--quiet"])
        assert status == 0, capsys.readouterr().err
        assert len(cluster.scheduler_info["workers"]) == 2
        # the trials (24) went through this scheduler, several transitions each
        assert cluster.scheduler.transition_counter >= 24
    assert (tmp_path / "out" / "noise.csv").read_bytes() == reference
    assert _children() <= before


def test_cli_study_dask_local_cluster_of_one_worker_matches_and_closes(reference, tmp_path, capsys):
    require("distributed", 'pip install "delta-pin[distributed]"')
    before = _children()
    setup_path = tmp_path / "setup.toml"
    setup_path.write_text(render_setup(_small_setup(), setup_path))
    status = cli.main(["study", "noise", "--setup", str(setup_path), "--out", str(tmp_path / "out"),
                       "--trials", str(TRIALS), "--seed", "3", "--dask", "--workers", "1", "--quiet"])
    assert status == 0, capsys.readouterr().err
    assert (tmp_path / "out" / "noise.csv").read_bytes() == reference
    assert _children() <= before


def test_another_seed_gives_another_csv(reference, tmp_path):
    # the identity above is not a constant output: the seed reaches the trials
    other = run_study("noise", _small_setup(), tmp_path, trials=TRIALS, seed=4, workers=1).read_bytes()
    assert other != reference
    stds = [float(r["std"]) for r in csv.DictReader(io.StringIO(other.decode()))]
    assert all(math.isfinite(s) for s in stds)


def test_dask_and_scheduler_together_are_refused(tmp_path, capsys):
    status = cli.main(["study", "noise", "--out", str(tmp_path), "--dask", "--scheduler", "tcp://127.0.0.1:1"])
    assert status == EXIT_INPUT
    assert "give one of them" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_without_dask_the_error_gives_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(IdentificationError, match=r"pip install 'delta-pin\[distributed\]'"):
        with dask_executor():
            pass


def test_local_cluster_workers_keep_glibc_default_allocator(monkeypatch):
    """dask's nanny would start workers with MALLOC_TRIM_THRESHOLD_=65536 (trials 20 % slower)."""
    import functools
    import os

    require("distributed", 'pip install "delta-pin[distributed]"')
    # a plain LocalCluster earlier in this process (a test above) leaves the variable in
    # os.environ, where every later child inherits it; a command starts without it
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    before = _children()
    with dask_executor(workers=1) as executor:
        assert executor.submit(functools.partial(os.getenv, "MALLOC_TRIM_THRESHOLD_", "unset")).result() == "unset"
        assert executor.submit(functools.partial(os.getenv, "OMP_NUM_THREADS", "unset")).result() == "1"
    assert _children() <= before
