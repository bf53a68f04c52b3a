"""Benchmark: the full co-design from one start (issue 14's target: <= 10 min on the
2-core machine).

Runs the outer loop of ``studies/codesign.toml`` from one start (default: the paper's
design) and prints, per round, the wall time of DP (the round's schedules), of the NLP and
the launch check, Ipopt's iterations and the combined fuel; then the total, the CPU time
of this process and the load average (other processes share the machine).

    python benchmarks/bench_codesign.py [--config studies/codesign.toml] [--start paper]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from psfhv_opt import codesign

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "studies" / "codesign.toml")
    parser.add_argument("--start", default="paper")
    args = parser.parse_args(argv)
    config = codesign.load_config(args.config)
    starts = dict(config.start_params())
    if args.start not in starts:
        raise SystemExit(f"start {args.start!r}: the config has {sorted(starts)}")
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (1 min) at the start")
    wall, cpu = time.perf_counter(), time.process_time()
    run = codesign.run_codesign(config, config.space.values(starts[args.start]), args.start)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    for r in run.rounds:
        print(
            f"round {r.index}: DP {r.dp_s:6.1f} s, NLP + launch check {r.nlp_s:6.1f} s, "
            f"{r.iterations:4d} iterations, {r.nlp_combined_l_per_100km:.4f} L/100 km "
            f"({r.status})"
        )
    print(
        f"co-design from {args.start!r}: {len(run.rounds)} rounds ({run.stop_reason}), "
        f"{run.iterations} iterations, {run.combined_l_per_100km:.4f} L/100 km"
    )
    print(
        f"wall {wall:.1f} s ({wall / 60:.2f} min), CPU of this process {cpu:.1f} s, "
        f"load average {os.getloadavg()[0]:.2f} (1 min) at the end"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
