"""Start-up: ``delta-calib --help`` and each command's ``--help`` against ``python -c "import numpy"``.

Each command is run ``--repeat`` times in a fresh process, interleaved with the numpy import so
that the load of a shared machine hits both alike; the medians' ratio is printed (numpy is the
floor every command pays). Run it with the ``delta-calib`` to measure on PATH (and PYTHONPATH).

    python benchmarks/bench_startup.py [--repeat 9]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

COMMANDS = ("calibrate", "resolve", "demo", "simulate", "identify", "fk", "ik", "plan", "view", "study", "compare")


def _seconds(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, capture_output=True, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9, help="runs of each, median reported (default %(default)s)")
    parser.add_argument("--all", action="store_true", help="also every command's --help (default: calibrate's)")
    args = parser.parse_args()
    cases = {"--help": ["delta-calib", "--help"]}
    for name in COMMANDS if args.all else ("calibrate",):
        cases[f"{name} --help"] = ["delta-calib", name, "--help"]
    floor: list[float] = []
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.repeat):
        floor.append(_seconds([sys.executable, "-c", "import numpy"]))
        for name, command in cases.items():
            times[name].append(_seconds(command))
    numpy_s = statistics.median(floor)
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; python -c 'import numpy': {numpy_s * 1e3:.0f} ms "
          f"(median of {args.repeat})")
    for name, values in times.items():
        median = statistics.median(values)
        print(f"delta-calib {name:18s} {median * 1e3:7.0f} ms  {median / numpy_s:5.2f}x import numpy")


if __name__ == "__main__":
    main()
