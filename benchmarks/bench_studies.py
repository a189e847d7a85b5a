"""Trials per second of the noise study with 1 and 2 worker processes.

Run: ``PYTHONPATH=. python benchmarks/bench_studies.py [trials]``.
"""

from __future__ import annotations

import sys
import tempfile
import time

from identification.campaign_setup import paper_setup
from identification.studies import run_study

POINTS = 12  # the noise study's points: 6 plane noise levels and 6 joint noise levels


def main(trials: int = 6) -> None:
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            run_study("noise", paper_setup(), folder, trials=trials, workers=workers)
            elapsed = time.perf_counter() - start
        rates[workers] = POINTS * trials / elapsed
        print(f"noise study, {workers} worker(s): {POINTS * trials} trials in {elapsed:.2f} s, "
              f"{rates[workers]:.2f} trials/s")
    print(f"speed-up 2 vs 1 workers: {rates[2] / rates[1]:.2f}x")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 6)
