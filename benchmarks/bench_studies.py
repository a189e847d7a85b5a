"""Trials per second of the noise study with 1 and 2 worker processes, and on dask.distributed.

The rate on 1 worker process is the reference measured in the same run; 2 processes and a
dask.distributed LocalCluster of 2 workers (if the distributed extra is installed; its start-up
is timed apart) are printed against it. Issue 10's target: >= 17 trials/s on 2 workers (1000
trials in under a minute). Check ``uptime`` first: on a shared machine only the ratios count.

Run: ``PYTHONPATH=. python benchmarks/bench_studies.py [trials] [--no-dask]``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

from identification.delta4.setup import paper_setup
from identification.delta4.studies.runner import dask_executor, run_study

POINTS = 12  # the noise study's points: 6 plane noise levels and 6 joint noise levels
TARGET = 17.0  # trials/s on 2 workers


def _rate(trials: int, **options) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        run_study("noise", paper_setup(), folder, trials=trials, **options)
        elapsed = time.perf_counter() - start
    return POINTS * trials / elapsed, elapsed


def main(trials: int = 6, dask: bool = True) -> None:
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    rates = {}
    for workers in (1, 2):
        rates[workers], elapsed = _rate(trials, workers=workers)
        print(f"noise study, {workers} worker process(es): {POINTS * trials} trials in {elapsed:.2f} s, "
              f"{rates[workers]:.2f} trials/s, {rates[workers] / rates[1]:.2f} x 1 worker")
    if dask:
        try:
            start = time.perf_counter()
            with dask_executor(workers=2) as executor:
                started = time.perf_counter() - start
                rate, elapsed = _rate(trials, executor=executor)
            print(f"noise study, dask LocalCluster of 2 workers: {POINTS * trials} trials in {elapsed:.2f} s "
                  f"(+{started:.2f} s start-up), {rate:.2f} trials/s, {rate / rates[1]:.2f} x 1 worker")
        except Exception as err:  # dask not installed: say so, keep the rest
            print(f"dask LocalCluster: not run ({err})")
    print(f"2 workers: {rates[2]:.2f} trials/s against the target {TARGET:g} "
          f"(1000 trials in {1000 / rates[2]:.0f} s)")


if __name__ == "__main__":
    positional = [a for a in sys.argv[1:] if not a.startswith("--")]
    main(int(positional[0]) if positional else 6, "--no-dask" not in sys.argv)
