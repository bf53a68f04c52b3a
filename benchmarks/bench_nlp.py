"""Benchmark: the NLP on full UDDS, warm-started from DP's trajectory and cold-started.

Prints the build time (once per design and cycle length), then for each start the Ipopt
iterations, the solve wall time and the re-simulated fuel, and the cold/warm ratios.
Target (issue 6): warm start <= 5 s and <= 200 iterations on a 2-core machine.

    python benchmarks/bench_nlp.py [--cycle UDDS] [--soc-init 0.6] [--schedule dp|ecms]
"""

from __future__ import annotations

import argparse
import time

from psfhv_opt.cycles import load_cycle
from psfhv_opt.params import default_params
from psfhv_opt.strategies import nlp, run_strategy


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycle", default="UDDS")
    parser.add_argument("--soc-init", type=float, default=0.6)
    parser.add_argument("--schedule", default="dp", choices=nlp.SCHEDULES)
    args = parser.parse_args(argv)
    params, cycle = default_params(), load_cycle(args.cycle)
    start = time.perf_counter()
    base = run_strategy(args.schedule, params, cycle, args.soc_init)
    print(f"{args.schedule} schedule on {cycle.name}: {base.summary['status']}, "
          f"{base.summary['fuel_g']:.1f} g, {time.perf_counter() - start:.2f} s")
    start = time.perf_counter()
    nlp.build_transcription(params, cycle.n_steps, "euler")
    print(f"build transcription: {time.perf_counter() - start:.2f} s ({cycle.n_steps} steps)")
    rows = {}
    for label, warm in (("warm", True), ("cold", False)):
        result = nlp.solve(params, cycle, args.soc_init, schedule=base, warm_start=warm)
        s = result.summary
        rows[label] = s
        print(f"{label}: {s['ipopt_status']}, {s['iterations']} iterations, solve "
              f"{s['nlp_solve_s']:.2f} s (incl. solver creation on first use), wall "
              f"{s['wall_s']:.2f} s, fuel {s['fuel_g']:.2f} g (schedule {s['schedule_fuel_g']:.2f} g), "
              f"status {s['status']}")
    warm, cold = rows["warm"], rows["cold"]
    print(f"cold/warm: solve time x{cold['nlp_solve_s'] / warm['nlp_solve_s']:.2f}, iterations "
          f"x{cold['iterations'] / max(warm['iterations'], 1):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
