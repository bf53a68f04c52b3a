"""How long the test suite takes: the default suite (the README's ``python -m pytest``) and
the integration tests that ``.ci/run`` adds (``-m integration``), with the slowest tests.

    python benchmarks/bench_suite.py                 # both, once each
    python benchmarks/bench_suite.py --runs 3        # the median of three runs of each
    python benchmarks/bench_suite.py --only default  # the default suite only

Targets (issue 21, a 2-core machine, idle): ``python -m pytest`` <= 5 min, the whole
``.ci/run`` <= 15 min (its install, both pytest calls and ruff). The load average is printed
before and after each run: on a shared machine the times are upper bounds.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SUITES = {"default": [], "integration": ["-m", "integration"]}
TARGET_S = {"default": 300.0}


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def run_once(name: str, durations: int) -> tuple[float, str, str, str]:
    """(wall [s], pytest's closing line, the slowest tests, load before -> after)."""
    before = _load()
    start = time.perf_counter()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            f"--durations={durations}",
            *SUITES[name],
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    lines = done.stdout.splitlines()
    closing = next(
        (line for line in reversed(lines) if re.search(r"\d+ (passed|failed)", line)),
        f"exit {done.returncode}",
    )
    head = next((i for i, line in enumerate(lines) if "slowest" in line), None)
    slowest = "\n".join(lines[head : head + durations + 1]) if head is not None else ""
    return wall, closing.strip("= "), slowest, f"{before} -> {_load()}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--only", choices=sorted(SUITES), action="append")
    parser.add_argument("--durations", type=int, default=15, help="slowest tests to list")
    args = parser.parse_args(argv)
    print(f"{os.cpu_count()} cores; load average (1, 5, 15 min) at the start: {_load()}")
    for name in args.only or list(SUITES):
        walls = []
        for index in range(args.runs):
            wall, closing, slowest, load = run_once(name, args.durations)
            walls.append(wall)
            print(f"{name} run {index + 1}: {wall:.0f} s ({closing}); load {load}")
        median = statistics.median(walls)
        target = TARGET_S.get(name)
        verdict = (
            ""
            if target is None
            else f"; target <= {target:.0f} s: {'met' if median <= target else 'NOT met'}"
        )
        print(f"{name}: median {median:.0f} s over {len(walls)} run(s){verdict}")
        if slowest:
            print(slowest)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
